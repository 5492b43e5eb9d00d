//! Camera intrinsics in OpenCV's own calibration file format: the YAML or XML that `cv::FileStorage`
//! writes, with `camera_matrix` (3x3), `distortion_coefficients` (4, 5, 8, 12 or 14 values),
//! `image_width` and `image_height`. This is what OpenCV's calibration samples write, so files made by
//! other tools load as they are.

use crate::error::{CameraError, CvContext, Result};
use opencv::core::{
    self, FileNodeTraitConst, FileStorage, FileStorageTrait, FileStorageTraitConst, Mat, MatTraitConst,
};
use opencv::prelude::*;
use std::path::Path;

#[derive(Debug, Clone, PartialEq)]
pub struct Intrinsics {
    /// Row-major camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], pixels.
    pub camera_matrix: [[f64; 3]; 3],
    /// OpenCV's distortion model (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1..s4[, tx, ty]]]]).
    pub distortion: Vec<f64>,
    pub width: u32,
    pub height: u32,
}

const DIST_LENGTHS: [usize; 6] = [0, 4, 5, 8, 12, 14];

impl Intrinsics {
    /// An ideal pinhole camera with the principal point at the image centre and square pixels.
    pub fn pinhole(width: u32, height: u32, focal_px: f64) -> Intrinsics {
        Intrinsics {
            camera_matrix: [
                [focal_px, 0.0, (width as f64 - 1.0) / 2.0],
                [0.0, focal_px, (height as f64 - 1.0) / 2.0],
                [0.0, 0.0, 1.0],
            ],
            distortion: vec![0.0; 5],
            width,
            height,
        }
    }

    pub fn fx(&self) -> f64 {
        self.camera_matrix[0][0]
    }
    pub fn fy(&self) -> f64 {
        self.camera_matrix[1][1]
    }
    pub fn cx(&self) -> f64 {
        self.camera_matrix[0][2]
    }
    pub fn cy(&self) -> f64 {
        self.camera_matrix[1][2]
    }

    pub fn has_distortion(&self) -> bool {
        self.distortion.iter().any(|d| *d != 0.0)
    }

    /// The camera matrix as a 3x3 CV_64F Mat.
    pub fn camera_mat(&self) -> Result<Mat> {
        Mat::from_slice_2d(&self.camera_matrix).cv("camera matrix")
    }

    /// The distortion coefficients as a 1xN CV_64F Mat (N = 0 gives an empty Mat: no distortion).
    pub fn distortion_mat(&self) -> Result<Mat> {
        if self.distortion.is_empty() {
            return Ok(Mat::default());
        }
        Mat::from_slice(&self.distortion)
            .and_then(|m| m.try_clone())
            .cv("distortion coefficients")
    }

    /// Project a point in the camera frame (metres) to pixels with the pinhole model, ignoring distortion.
    pub fn project_pinhole(&self, p: [f64; 3]) -> [f64; 2] {
        [
            self.fx() * p[0] / p[2] + self.cx(),
            self.fy() * p[1] / p[2] + self.cy(),
        ]
    }

    fn check(&self, origin: &str) -> Result<()> {
        let err = |reason: String| CameraError::Intrinsics {
            path: origin.to_string(),
            reason,
        };
        let k = &self.camera_matrix;
        if !k.iter().flatten().all(|v| v.is_finite()) {
            return Err(err("camera_matrix has a value that is not finite".into()));
        }
        if !(k[0][0] > 0.0 && k[1][1] > 0.0) {
            return Err(err(format!(
                "camera_matrix: focal lengths must be positive, got fx={} fy={}",
                k[0][0], k[1][1]
            )));
        }
        if k[1][0] != 0.0 || k[2][0] != 0.0 || k[2][1] != 0.0 || (k[2][2] - 1.0).abs() > 1e-9 {
            return Err(err(
                "camera_matrix: not of the form [[fx,s,cx],[0,fy,cy],[0,0,1]]".into(),
            ));
        }
        if !DIST_LENGTHS.contains(&self.distortion.len()) {
            return Err(err(format!(
                "distortion_coefficients: {} values; OpenCV takes 4, 5, 8, 12 or 14",
                self.distortion.len()
            )));
        }
        if !self.distortion.iter().all(|v| v.is_finite()) {
            return Err(err(
                "distortion_coefficients has a value that is not finite".into()
            ));
        }
        if self.width == 0 || self.height == 0 {
            return Err(err(format!("image size {}x{} is empty", self.width, self.height)));
        }
        Ok(())
    }

    /// Read a FileStorage file (`.yml`, `.yaml`, `.xml`, `.json`).
    pub fn load(path: &Path) -> Result<Intrinsics> {
        let origin = path.display().to_string();
        let err = |reason: String| CameraError::Intrinsics {
            path: origin.clone(),
            reason,
        };
        if !path.is_file() {
            return Err(err("no such file".into()));
        }
        // FileStorage throws on syntax errors; its message names the line.
        let fs = FileStorage::new(path, core::FileStorage_Mode::READ as i32, "")
            .map_err(|e| err(format!("not a readable OpenCV FileStorage file: {}", e.message)))?;
        if !fs.is_opened().unwrap_or(false) {
            return Err(err("OpenCV cannot open it as FileStorage (YAML/XML/JSON)".into()));
        }
        let node = |name: &str| -> Result<core::FileNode> {
            let n = fs.get(name).map_err(|e| err(format!("{name}: {}", e.message)))?;
            if n.is_none().unwrap_or(true) || n.empty().unwrap_or(true) {
                return Err(err(format!("missing field `{name}`")));
            }
            Ok(n)
        };
        // FileNode::mat() allocates rows x cols x channels elements before it counts the data: one changed
        // byte in `cols` made it ask for 48 GiB (camera_files fuzz target, docs/FUZZING.md). So the node's
        // shape is read and checked first, and only a matrix of an accepted shape reaches mat().
        let read_mat = |name: &str, shapes: &[(i32, i32)]| -> Result<Vec<f64>> {
            let n = node(name)?;
            check_matrix_node(&n, name, shapes).map_err(err)?;
            let m = n
                .mat()
                .map_err(|e| err(format!("{name}: not a matrix ({})", e.message)))?;
            if m.empty() {
                return Err(err(format!(
                    "{name}: not a matrix (write it as an opencv-matrix)"
                )));
            }
            let mut m64 = Mat::default();
            m.convert_to(&mut m64, core::CV_64F, 1.0, 0.0)
                .map_err(|e| err(format!("{name}: {}", e.message)))?;
            let m64 = if m64.is_continuous() {
                m64
            } else {
                m64.try_clone().cv("copy")?
            };
            let values = m64
                .data_typed::<f64>()
                .map_err(|e| err(format!("{name}: {}", e.message)))?;
            Ok(values.to_vec())
        };
        let read_int = |name: &str| -> Result<u32> {
            let n = node(name)?;
            if !n.is_int().unwrap_or(false) {
                return Err(err(format!("{name}: not an integer")));
            }
            let v = n.to_i32().map_err(|e| err(format!("{name}: {}", e.message)))?;
            u32::try_from(v).map_err(|_| err(format!("{name}: negative ({v})")))
        };
        let k = read_mat("camera_matrix", &[(3, 3)])?;
        if k.len() != 9 {
            return Err(err(format!(
                "camera_matrix: {} values, expected a 3x3 matrix",
                k.len()
            )));
        }
        let dist_shapes: Vec<(i32, i32)> = DIST_LENGTHS
            .iter()
            .filter(|n| **n > 0)
            .flat_map(|n| [(1, *n as i32), (*n as i32, 1)])
            .collect();
        let distortion = read_mat("distortion_coefficients", &dist_shapes)?;
        let width = read_int("image_width")?;
        let height = read_int("image_height")?;
        let intr = Intrinsics {
            camera_matrix: [[k[0], k[1], k[2]], [k[3], k[4], k[5]], [k[6], k[7], k[8]]],
            distortion,
            width,
            height,
        };
        intr.check(&origin)?;
        Ok(intr)
    }

    /// Write a FileStorage file; the format follows the extension (`.yml`/`.yaml`, `.xml`, `.json`).
    /// `extra` adds scalar fields (e.g. the calibration's RMS error). Written to a temporary name and
    /// renamed, so a failed write never leaves a file that looks whole.
    pub fn save(&self, path: &Path, extra: &[(&str, f64)]) -> Result<()> {
        let origin = path.display().to_string();
        self.check(&origin)?;
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("yml")
            .to_ascii_lowercase();
        if !["yml", "yaml", "xml", "json"].contains(&ext.as_str()) {
            return Err(CameraError::Intrinsics {
                path: origin,
                reason: "extension must be .yml, .yaml, .xml or .json (OpenCV picks the format from it)"
                    .into(),
            });
        }
        let file_name = path
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_default();
        let tmp = path.with_file_name(format!(".{file_name}.tmp.{ext}"));
        let write = || -> opencv::Result<()> {
            let mut fs = FileStorage::new(&tmp, core::FileStorage_Mode::WRITE as i32, "")?;
            fs.write_i32("image_width", self.width as i32)?;
            fs.write_i32("image_height", self.height as i32)?;
            fs.write_mat("camera_matrix", &self.camera_mat().map_err(to_cv_error)?)?;
            let dist = Mat::from_slice(&self.distortion)?.try_clone()?;
            fs.write_mat("distortion_coefficients", &dist)?;
            for (name, value) in extra {
                fs.write_f64(name, *value)?;
            }
            fs.release()
        };
        write().map_err(|e| CameraError::Intrinsics {
            path: origin.clone(),
            reason: format!("cannot write: {}", e.message),
        })?;
        std::fs::rename(&tmp, path).map_err(|source| CameraError::Io { path: origin, source })
    }
}

/// Check an `opencv-matrix` node's shape before FileNode::mat() allocates from it: a map with integer
/// `rows` and `cols` forming one of `shapes`, no n-dimensional `sizes`, a one-channel element type `dt`,
/// and a `data` sequence of exactly rows x cols values. The error names the field and what it holds.
fn check_matrix_node(
    n: &core::FileNode,
    name: &str,
    shapes: &[(i32, i32)],
) -> std::result::Result<(), String> {
    let expected = || {
        let list: Vec<String> = shapes.iter().map(|(r, c)| format!("{r}x{c}")).collect();
        list.join(", ")
    };
    let cv = |what: &str, e: opencv::Error| format!("{name}: {what}: {}", e.message);
    if !n.is_map().map_err(|e| cv("node", e))? {
        return Err(format!(
            "{name}: not a matrix (write it as an opencv-matrix with rows, cols, dt, data)"
        ));
    }
    let child = |key: &str| n.get(key).map_err(|e| cv(key, e));
    let present = |c: &core::FileNode| !(c.is_none().unwrap_or(true) || c.empty().unwrap_or(true));
    if present(&child("sizes")?) {
        return Err(format!(
            "{name}: an n-dimensional matrix (`sizes`); expected {}",
            expected()
        ));
    }
    let int = |key: &str| -> std::result::Result<i32, String> {
        let c = child(key)?;
        if !present(&c) || !c.is_int().unwrap_or(false) {
            return Err(format!("{name}: `{key}` is missing or not an integer"));
        }
        c.to_i32().map_err(|e| cv(key, e))
    };
    let (rows, cols) = (int("rows")?, int("cols")?);
    if !shapes.contains(&(rows, cols)) {
        return Err(format!("{name}: a {rows}x{cols} matrix; expected {}", expected()));
    }
    let dt = child("dt")?;
    let dt = if dt.is_string().unwrap_or(false) {
        dt.to_string().map_err(|e| cv("dt", e))?
    } else {
        String::new()
    };
    // One element type letter (uchar, char, ushort, short, int, float, double); a count before it
    // ("3d") would mean that many channels per element.
    if dt.len() != 1 || !"ucwsifd".contains(dt.as_str()) {
        return Err(format!(
            "{name}: element type `dt` is {dt:?}; expected one of u, c, w, s, i, f, d"
        ));
    }
    let data = child("data")?;
    let count = if data.is_seq().unwrap_or(false) {
        data.size().map_err(|e| cv("data", e))?
    } else {
        0
    };
    if count != (rows * cols) as usize {
        return Err(format!(
            "{name}: `data` holds {count} values, a {rows}x{cols} matrix needs {}",
            rows * cols
        ));
    }
    Ok(())
}

fn to_cv_error(e: CameraError) -> opencv::Error {
    opencv::Error::new(core::StsError, e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_yaml_and_xml() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut intr = Intrinsics::pinhole(640, 480, 610.5);
        intr.distortion = vec![0.1, -0.05, 0.001, 0.002, 0.01];
        for name in ["cam.yml", "cam.xml"] {
            let p = dir.path().join(name);
            intr.save(&p, &[("avg_reprojection_error", 0.25)]).expect("save");
            let back = Intrinsics::load(&p).expect("load");
            assert_eq!(back, intr, "{name}");
        }
    }

    #[test]
    fn missing_field_is_named() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("cam.yml");
        std::fs::write(
            &p,
            "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   \
             cols: 3\n   dt: d\n   data: [ 600., 0., 320., 0., 600., 240., 0., 0., 1. ]\n",
        )
        .expect("write");
        let e = Intrinsics::load(&p).unwrap_err().to_string();
        assert!(
            e.contains("missing field `distortion_coefficients`") && e.contains("cam.yml"),
            "{e}"
        );
        std::fs::write(&p, "this is: [not, yaml").expect("write");
        let e = Intrinsics::load(&p).unwrap_err().to_string();
        assert!(e.contains("cam.yml"), "{e}");
        let e = Intrinsics::load(&dir.path().join("none.yml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("no such file"), "{e}");
    }
}
