//! ArUco dictionaries by OpenCV's names (`DICT_4X4_50`, ...), as cube files and the CLI spell them.

use crate::error::{CvContext, Result};
use opencv::aruco;
use opencv::core::Ptr;

/// One of OpenCV's predefined dictionaries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ArucoDict {
    /// OpenCV's name, e.g. `DICT_4X4_50`.
    pub name: &'static str,
    /// OpenCV's `PREDEFINED_DICTIONARY_NAME` value.
    pub code: i32,
    /// Number of markers: valid ids are `0..size`.
    pub size: u32,
}

/// OpenCV's predefined dictionaries in its own order (the code is the index).
const DICTS: [(&str, u32); 21] = [
    ("DICT_4X4_50", 50),
    ("DICT_4X4_100", 100),
    ("DICT_4X4_250", 250),
    ("DICT_4X4_1000", 1000),
    ("DICT_5X5_50", 50),
    ("DICT_5X5_100", 100),
    ("DICT_5X5_250", 250),
    ("DICT_5X5_1000", 1000),
    ("DICT_6X6_50", 50),
    ("DICT_6X6_100", 100),
    ("DICT_6X6_250", 250),
    ("DICT_6X6_1000", 1000),
    ("DICT_7X7_50", 50),
    ("DICT_7X7_100", 100),
    ("DICT_7X7_250", 250),
    ("DICT_7X7_1000", 1000),
    ("DICT_ARUCO_ORIGINAL", 1024),
    ("DICT_APRILTAG_16h5", 30),
    ("DICT_APRILTAG_25h9", 35),
    ("DICT_APRILTAG_36h10", 2320),
    ("DICT_APRILTAG_36h11", 587),
];

impl ArucoDict {
    /// Look a dictionary up by OpenCV's name (case-insensitive; the `DICT_` prefix may be left off).
    pub fn by_name(name: &str) -> Option<ArucoDict> {
        let wanted = name.trim().to_ascii_uppercase();
        let wanted = wanted.strip_prefix("DICT_").unwrap_or(&wanted).to_string();
        DICTS.iter().enumerate().find_map(|(code, (n, size))| {
            (n[5..].to_ascii_uppercase() == wanted).then_some(ArucoDict {
                name: n,
                code: code as i32,
                size: *size,
            })
        })
    }

    /// All names, for error messages.
    pub fn known_names() -> String {
        DICTS.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", ")
    }

    /// OpenCV's dictionary object.
    pub fn load(&self) -> Result<Ptr<aruco::Dictionary>> {
        aruco::get_predefined_dictionary_i32(self.code).cv(&format!("loading dictionary {}", self.name))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_map_to_opencv_codes() {
        assert_eq!(ArucoDict::by_name("DICT_4X4_50").map(|d| d.code), Some(0));
        assert_eq!(ArucoDict::by_name("dict_6x6_250").map(|d| d.code), Some(10));
        assert_eq!(
            ArucoDict::by_name("APRILTAG_36h11").map(|d| (d.code, d.size)),
            Some((20, 587))
        );
        assert!(ArucoDict::by_name("DICT_4X4_51").is_none());
    }
}
