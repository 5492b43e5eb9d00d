//! Cube description files (TOML): which ArUco markers sit where on each face of a cube.
//!
//! The cube frame has its origin at the cube's centre. Each face has its own frame: origin at the face's
//! centre, z along the outward normal, x and y in the face plane (the table below). A marker lies in its
//! face with its own top edge toward the face's +y, so its frame is OpenCV's standard marker frame
//! (corners TL, TR, BR, BL at (-L/2, L/2), (L/2, L/2), (L/2, -L/2), (-L/2, -L/2)) shifted to its centre.
//!
//! | face | x  | y  | z (outward) |
//! |------|----|----|-------------|
//! | +x   | +y | +z | +x          |
//! | -x   | -y | +z | -x          |
//! | +y   | -x | +z | +y          |
//! | -y   | +x | +z | -y          |
//! | +z   | +x | +y | +z          |
//! | -z   | +x | -y | -z          |
//!
//! ```toml
//! [[cube]]
//! id = 0                      # cube id (engine::devices::HAND_CUBE_ID = 0 is the hand cube)
//! name = "hand"
//! edge = 0.06                 # metres
//! dictionary = "DICT_4X4_100" # OpenCV's name
//! marker_size = 0.025         # metres, default for every face
//!
//! [[cube.face]]
//! side = "+x"
//! ids = [0, 1, 2, 3]          # 2x2 layout in reading order: top-left, top-right, bottom-left, bottom-right
//! # spacing = 0.03            # centre-to-centre distance of the 2x2 layout (default edge / 2)
//! # centers = [[x, y], ...]   # or explicit marker centres in the face frame, metres, in the order of ids
//! # marker_size = 0.025       # per-face override
//! ```

use crate::dictionary::ArucoDict;
use crate::error::{CameraError, Result};
use nalgebra::{Matrix3, Point3, Vector3};
use serde::Deserialize;
use std::collections::HashMap;
use std::path::Path;

/// The six faces of a cube.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Side {
    PosX,
    NegX,
    PosY,
    NegY,
    PosZ,
    NegZ,
}

impl Side {
    pub const ALL: [Side; 6] = [
        Side::PosX,
        Side::NegX,
        Side::PosY,
        Side::NegY,
        Side::PosZ,
        Side::NegZ,
    ];

    pub fn parse(s: &str) -> Option<Side> {
        Some(match s.trim() {
            "+x" | "x" => Side::PosX,
            "-x" => Side::NegX,
            "+y" | "y" => Side::PosY,
            "-y" => Side::NegY,
            "+z" | "z" => Side::PosZ,
            "-z" => Side::NegZ,
            _ => return None,
        })
    }

    pub fn name(&self) -> &'static str {
        match self {
            Side::PosX => "+x",
            Side::NegX => "-x",
            Side::PosY => "+y",
            Side::NegY => "-y",
            Side::PosZ => "+z",
            Side::NegZ => "-z",
        }
    }

    /// Rotation from the face frame to the cube frame (columns: the face's x, y, z axes in cube axes).
    pub fn rotation(&self) -> Matrix3<f64> {
        let (x, y, z) = match self {
            Side::PosX => (Vector3::y(), Vector3::z(), Vector3::x()),
            Side::NegX => (-Vector3::y(), Vector3::z(), -Vector3::x()),
            Side::PosY => (-Vector3::x(), Vector3::z(), Vector3::y()),
            Side::NegY => (Vector3::x(), Vector3::z(), -Vector3::y()),
            Side::PosZ => (Vector3::x(), Vector3::y(), Vector3::z()),
            Side::NegZ => (Vector3::x(), -Vector3::y(), -Vector3::z()),
        };
        Matrix3::from_columns(&[x, y, z])
    }
}

/// One marker on a face.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerSpec {
    pub id: u32,
    /// Centre in the face frame, metres.
    pub center: [f64; 2],
    /// Side length of the marker's black square, metres.
    pub size: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct FaceSpec {
    pub side: Side,
    pub markers: Vec<MarkerSpec>,
}

/// A validated cube.
#[derive(Debug, Clone, PartialEq)]
pub struct CubeSpec {
    pub id: u32,
    pub name: String,
    /// Edge length, metres.
    pub edge: f64,
    pub dictionary: ArucoDict,
    pub faces: Vec<FaceSpec>,
}

/// Where a marker's corners sit on its cube.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerPlacement {
    pub id: u32,
    pub side: Side,
    pub size: f64,
    /// Corners TL, TR, BR, BL in the cube frame, metres.
    pub corners: [Point3<f64>; 4],
    /// Corners TL, TR, BR, BL in the face frame (z = 0), metres.
    pub face_corners: [[f64; 2]; 4],
}

impl FaceSpec {
    /// Face centre in the cube frame.
    pub fn center(&self, edge: f64) -> Point3<f64> {
        Point3::from(self.side.rotation().column(2) * (edge / 2.0))
    }

    /// Face-frame point (z = 0) to the cube frame.
    pub fn to_cube(&self, edge: f64, xy: [f64; 2]) -> Point3<f64> {
        self.center(edge) + self.side.rotation() * Vector3::new(xy[0], xy[1], 0.0)
    }
}

impl MarkerSpec {
    /// Corners TL, TR, BR, BL in the face frame, the order OpenCV's detector returns them.
    pub fn face_corners(&self) -> [[f64; 2]; 4] {
        let h = self.size / 2.0;
        let [cx, cy] = self.center;
        [
            [cx - h, cy + h],
            [cx + h, cy + h],
            [cx + h, cy - h],
            [cx - h, cy - h],
        ]
    }
}

impl CubeSpec {
    /// Every marker with its corners in the cube frame.
    pub fn placements(&self) -> Vec<MarkerPlacement> {
        let mut out = Vec::new();
        for face in &self.faces {
            for m in &face.markers {
                let fc = m.face_corners();
                out.push(MarkerPlacement {
                    id: m.id,
                    side: face.side,
                    size: m.size,
                    corners: fc.map(|c| face.to_cube(self.edge, c)),
                    face_corners: fc,
                });
            }
        }
        out
    }

    /// The same cube, markers and layout at another edge length: every length scaled by `edge / self.edge`
    /// (what `--camera sim-render` draws for a simulator whose cubes have another size than the files').
    pub fn scaled_to(&self, edge: f64) -> CubeSpec {
        let k = edge / self.edge;
        let mut out = self.clone();
        out.edge = edge;
        for m in out.faces.iter_mut().flat_map(|f| f.markers.iter_mut()) {
            m.center = [m.center[0] * k, m.center[1] * k];
            m.size *= k;
        }
        out
    }

    pub fn marker_ids(&self) -> impl Iterator<Item = u32> + '_ {
        self.faces.iter().flat_map(|f| f.markers.iter().map(|m| m.id))
    }

    /// Check geometry and ids; `origin` names the file for the error.
    pub fn validate(&self, origin: &str) -> Result<()> {
        let err = |reason: String| CameraError::CubeFile {
            path: origin.to_string(),
            reason: format!("cube {} ({:?}): {reason}", self.id, self.name),
        };
        if !(self.edge.is_finite() && self.edge > 0.0) {
            return Err(err(format!(
                "edge must be a positive length in metres, got {}",
                self.edge
            )));
        }
        if self.faces.is_empty() {
            return Err(err("no faces: give at least one [[cube.face]]".into()));
        }
        let mut seen_sides = Vec::new();
        let mut seen_ids: HashMap<u32, Side> = HashMap::new();
        let half = self.edge / 2.0;
        // A print tolerance of 0.1 mm: layouts computed in decimal metres land on the edge exactly.
        let tol = 1e-4;
        for face in &self.faces {
            let side = face.side.name();
            if seen_sides.contains(&face.side) {
                return Err(err(format!("face {side} is described twice")));
            }
            seen_sides.push(face.side);
            if face.markers.is_empty() {
                return Err(err(format!("face {side}: no marker ids")));
            }
            for (i, m) in face.markers.iter().enumerate() {
                if m.id >= self.dictionary.size {
                    return Err(err(format!(
                        "face {side}: marker id {} is outside {} (ids 0..{})",
                        m.id,
                        self.dictionary.name,
                        self.dictionary.size - 1
                    )));
                }
                if let Some(other) = seen_ids.insert(m.id, face.side) {
                    return Err(err(format!(
                        "duplicate marker id {} (on face {} and face {side})",
                        m.id,
                        other.name()
                    )));
                }
                if !(m.size.is_finite() && m.size > 0.0) {
                    return Err(err(format!(
                        "face {side}: marker {} size must be positive, got {}",
                        m.id, m.size
                    )));
                }
                if !m.center.iter().all(|c| c.is_finite()) {
                    return Err(err(format!("face {side}: marker {} centre is not finite", m.id)));
                }
                let reach = m.center[0].abs().max(m.center[1].abs()) + m.size / 2.0;
                if reach > half + tol {
                    return Err(err(format!(
                        "face {side}: marker {} (size {} m at {:?}) reaches {:.4} m from the face centre, past \
                         the edge at {:.4} m",
                        m.id, m.size, m.center, reach, half
                    )));
                }
                for other in &face.markers[..i] {
                    let dx = (m.center[0] - other.center[0]).abs();
                    let dy = (m.center[1] - other.center[1]).abs();
                    let min = (m.size + other.size) / 2.0;
                    if dx < min - tol && dy < min - tol {
                        return Err(err(format!(
                            "face {side}: markers {} and {} overlap",
                            other.id, m.id
                        )));
                    }
                }
            }
        }
        Ok(())
    }
}

/// Several cubes that are detected together (their marker ids must not collide).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CubeSet {
    pub cubes: Vec<CubeSpec>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileToml {
    cube: Vec<CubeToml>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CubeToml {
    id: u32,
    #[serde(default)]
    name: Option<String>,
    edge: f64,
    dictionary: String,
    #[serde(default)]
    marker_size: Option<f64>,
    face: Vec<FaceToml>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FaceToml {
    side: String,
    ids: Vec<u32>,
    #[serde(default)]
    marker_size: Option<f64>,
    #[serde(default)]
    spacing: Option<f64>,
    #[serde(default)]
    centers: Option<Vec<[f64; 2]>>,
}

impl CubeSet {
    /// Parse one cube file. `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<CubeSet> {
        let file_err = |reason: String| CameraError::CubeFile {
            path: origin.to_string(),
            reason,
        };
        let file: FileToml =
            toml::from_str(text).map_err(|e| file_err(e.to_string().trim_end().to_string()))?;
        if file.cube.is_empty() {
            return Err(file_err("no [[cube]] tables".into()));
        }
        let mut set = CubeSet::default();
        for c in file.cube {
            let name = c.name.clone().unwrap_or_else(|| format!("cube{}", c.id));
            let cube_err = |reason: String| file_err(format!("cube {} ({name:?}): {reason}", c.id));
            let dictionary = ArucoDict::by_name(&c.dictionary).ok_or_else(|| {
                cube_err(format!(
                    "unknown ArUco dictionary {:?} (OpenCV's names: {})",
                    c.dictionary,
                    ArucoDict::known_names()
                ))
            })?;
            let mut faces = Vec::new();
            for f in c.face {
                let side = Side::parse(&f.side).ok_or_else(|| {
                    cube_err(format!(
                        "unknown face side {:?} (use +x, -x, +y, -y, +z or -z)",
                        f.side
                    ))
                })?;
                let size = f.marker_size.or(c.marker_size).ok_or_else(|| {
                    cube_err(format!(
                        "face {}: no marker_size (give it on the face or the cube)",
                        f.side
                    ))
                })?;
                let centers = match (f.centers, f.spacing) {
                    (Some(_), Some(_)) => {
                        return Err(cube_err(format!(
                            "face {}: give either centers or spacing, not both",
                            f.side
                        )))
                    }
                    (Some(cs), None) => {
                        if cs.len() != f.ids.len() {
                            return Err(cube_err(format!(
                                "face {}: {} ids but {} centers",
                                f.side,
                                f.ids.len(),
                                cs.len()
                            )));
                        }
                        cs
                    }
                    (None, spacing) => {
                        if f.ids.len() != 4 {
                            return Err(cube_err(format!(
                                "face {}: the default 2x2 layout needs 4 ids, got {} (or give centers)",
                                f.side,
                                f.ids.len()
                            )));
                        }
                        let s = spacing.unwrap_or(c.edge / 2.0) / 2.0;
                        vec![[-s, s], [s, s], [-s, -s], [s, -s]]
                    }
                };
                faces.push(FaceSpec {
                    side,
                    markers: f
                        .ids
                        .iter()
                        .zip(centers)
                        .map(|(&id, center)| MarkerSpec { id, center, size })
                        .collect(),
                });
            }
            let cube = CubeSpec {
                id: c.id,
                name,
                edge: c.edge,
                dictionary,
                faces,
            };
            cube.validate(origin)?;
            set.add(cube, origin)?;
        }
        Ok(set)
    }

    pub fn load(path: &Path) -> Result<CubeSet> {
        let text = std::fs::read_to_string(path).map_err(|e| CameraError::CubeFile {
            path: path.display().to_string(),
            reason: format!("cannot read: {e}"),
        })?;
        CubeSet::parse(&text, &path.display().to_string())
    }

    /// Load several files into one set (ids must stay distinct across them).
    pub fn load_all<P: AsRef<Path>>(paths: &[P]) -> Result<CubeSet> {
        let mut set = CubeSet::default();
        for p in paths {
            let origin = p.as_ref().display().to_string();
            for cube in CubeSet::load(p.as_ref())?.cubes {
                set.add(cube, &origin)?;
            }
        }
        Ok(set)
    }

    /// Add a cube; its cube id and marker ids must be new to the set (marker ids per dictionary).
    pub fn add(&mut self, cube: CubeSpec, origin: &str) -> Result<()> {
        let err = |reason: String| CameraError::CubeFile {
            path: origin.to_string(),
            reason,
        };
        cube.validate(origin)?;
        if let Some(other) = self.cubes.iter().find(|c| c.id == cube.id) {
            return Err(err(format!(
                "duplicate cube id {} ({:?} and {:?})",
                cube.id, other.name, cube.name
            )));
        }
        for other in self.cubes.iter().filter(|c| c.dictionary == cube.dictionary) {
            if let Some(id) = cube.marker_ids().find(|id| other.marker_ids().any(|o| o == *id)) {
                return Err(err(format!(
                    "duplicate marker id {id} in {}: on cube {} ({:?}) and cube {} ({:?})",
                    cube.dictionary.name, other.id, other.name, cube.id, cube.name
                )));
            }
        }
        self.cubes.push(cube);
        Ok(())
    }

    pub fn get(&self, id: u32) -> Option<&CubeSpec> {
        self.cubes.iter().find(|c| c.id == id)
    }

    /// The default cubes shipped in the repository's `cubes/` folder (hand cube 0, target cubes 1 and 2),
    /// built in so a bare `softgrasp vision detect` works without the files at hand.
    pub fn builtin() -> CubeSet {
        let mut set = CubeSet::default();
        for (origin, text) in [("cubes/hand.toml", HAND_TOML), ("cubes/target.toml", TARGET_TOML)] {
            // The shipped files are checked by the `builtin_cubes_parse` test, so this cannot fail.
            if let Ok(s) = CubeSet::parse(text, origin) {
                for c in s.cubes {
                    let _ = set.add(c, origin);
                }
            }
        }
        set
    }
}

/// The shipped cube files, compiled in.
pub const HAND_TOML: &str = include_str!("../../../cubes/hand.toml");
pub const TARGET_TOML: &str = include_str!("../../../cubes/target.toml");

#[cfg(test)]
mod tests {
    use super::*;

    fn one_face(extra: &str, ids: &str) -> String {
        format!(
            "[[cube]]\nid = 5\nedge = 0.06\ndictionary = \"DICT_4X4_50\"\nmarker_size = 0.025\n{extra}\n\
             [[cube.face]]\nside = \"+z\"\nids = {ids}\n"
        )
    }

    #[test]
    fn builtin_cubes_parse() {
        let hand = CubeSet::parse(HAND_TOML, "hand").expect("hand.toml");
        let target = CubeSet::parse(TARGET_TOML, "target").expect("target.toml");
        assert_eq!(hand.cubes.len(), 1);
        assert_eq!(hand.cubes[0].id, softgrasp_hal::devices::HAND_CUBE_ID);
        assert!(target.cubes.iter().all(|c| c.id >= 1));
        let all = CubeSet::builtin();
        assert_eq!(all.cubes.len(), hand.cubes.len() + target.cubes.len());
        for c in &all.cubes {
            assert_eq!(c.faces.len(), 6, "cube {}", c.id);
            assert!(c.faces.iter().all(|f| f.markers.len() == 4));
        }
    }

    #[test]
    fn face_frames_are_right_handed_and_outward() {
        for s in Side::ALL {
            let r = s.rotation();
            assert!((r.determinant() - 1.0).abs() < 1e-12, "{s:?}");
            let f = FaceSpec {
                side: s,
                markers: vec![],
            };
            assert!((f.center(2.0).coords - r.column(2)).norm() < 1e-12);
        }
    }

    #[test]
    fn scaled_cube_scales_every_length() {
        let hand = CubeSet::builtin().get(0).expect("hand").clone();
        let small = hand.scaled_to(0.04);
        assert_eq!(small.edge, 0.04);
        let k = 0.04 / hand.edge;
        for (a, b) in hand.placements().iter().zip(small.placements()) {
            assert_eq!(a.id, b.id);
            assert!((b.size - a.size * k).abs() < 1e-12);
            for (p, q) in a.corners.iter().zip(b.corners) {
                assert!((q.coords - p.coords * k).norm() < 1e-12, "marker {}", a.id);
            }
        }
        small.validate("scaled").expect("a scaled valid cube is valid");
    }

    #[test]
    fn corners_follow_opencv_marker_order() {
        let set = CubeSet::parse(&one_face("", "[0, 1, 2, 3]"), "t").expect("parse");
        let p = &set.cubes[0].placements()[0];
        // Top-left marker of the +z face: TL corner at (-s - L/2, s + L/2, edge/2) with s = 0.015.
        let tl = p.corners[0];
        assert!((tl - Point3::new(-0.0275, 0.0275, 0.03)).norm() < 1e-12, "{tl}");
        let br = p.corners[2];
        assert!((br - Point3::new(-0.0025, 0.0025, 0.03)).norm() < 1e-12, "{br}");
    }

    #[test]
    fn bad_files_name_the_problem() {
        let dup = CubeSet::parse(&one_face("", "[0, 1, 1, 3]"), "dup.toml")
            .unwrap_err()
            .to_string();
        assert!(
            dup.contains("dup.toml") && dup.contains("duplicate marker id 1"),
            "{dup}"
        );
        let dict = CubeSet::parse(
            &one_face("", "[0, 1, 2, 3]").replace("4X4_50", "4X4_51"),
            "d.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(
            dict.contains("unknown ArUco dictionary \"DICT_4X4_51\""),
            "{dict}"
        );
        let range = CubeSet::parse(&one_face("", "[0, 1, 2, 50]"), "r")
            .unwrap_err()
            .to_string();
        assert!(range.contains("marker id 50 is outside DICT_4X4_50"), "{range}");
        let past = CubeSet::parse(&one_face("", "[0, 1, 2, 3]").replace("0.025", "0.04"), "p")
            .unwrap_err()
            .to_string();
        assert!(past.contains("past the edge"), "{past}");
        let overlap = CubeSet::parse(
            &one_face("", "[0, 1, 2, 3]").replace("ids = [0, 1, 2, 3]", "ids = [0, 1, 2, 3]\nspacing = 0.02"),
            "o",
        )
        .unwrap_err()
        .to_string();
        assert!(overlap.contains("overlap"), "{overlap}");
        let edge = CubeSet::parse(
            &one_face("", "[0, 1, 2, 3]").replace("edge = 0.06", "edge = -1.0"),
            "e",
        )
        .unwrap_err()
        .to_string();
        assert!(edge.contains("edge must be a positive"), "{edge}");
        let side = CubeSet::parse(&one_face("", "[0, 1, 2, 3]").replace("\"+z\"", "\"top\""), "s")
            .unwrap_err()
            .to_string();
        assert!(side.contains("unknown face side \"top\""), "{side}");
        let syntax = CubeSet::parse("[[cube]]\nid = \"x\"", "syn.toml")
            .unwrap_err()
            .to_string();
        assert!(syntax.contains("syn.toml"), "{syntax}");
    }

    #[test]
    fn marker_ids_collide_across_cubes() {
        let mut set = CubeSet::parse(&one_face("", "[0, 1, 2, 3]"), "a").expect("a");
        let other =
            CubeSet::parse(&one_face("", "[3, 4, 5, 6]").replace("id = 5", "id = 6"), "b").expect("b");
        let e = set.add(other.cubes[0].clone(), "b.toml").unwrap_err().to_string();
        assert!(e.contains("duplicate marker id 3"), "{e}");
        let same = set.add(set.cubes[0].clone(), "c.toml").unwrap_err().to_string();
        assert!(same.contains("duplicate cube id 5"), "{same}");
    }
}
