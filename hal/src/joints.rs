//! The NAO right arm's joints, limits and maximum speeds: the one place these published facts live
//! (`shared/reference/nao-right-arm.md`, from Aldebaran's H25 documentation and the `nao_description`
//! URDF). Everything else (simulator, safety decorators, drivers, babbling ranges) reads them from here.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::ops::{Index, IndexMut};
use std::str::FromStr;

/// A joint of NAO's right arm, in the chain order NAOqi uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Joint {
    RShoulderPitch,
    RShoulderRoll,
    RElbowYaw,
    RElbowRoll,
    RWristYaw,
}

/// Published limits and speed of one joint (radians, radians per second).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointSpec {
    pub joint: Joint,
    pub min: f64,
    pub max: f64,
    pub max_speed: f64,
}

/// The right arm, in chain order. Limits and speeds as published for NAO V5 (H25).
pub const RIGHT_ARM: [JointSpec; 5] = [
    JointSpec {
        joint: Joint::RShoulderPitch,
        min: -2.08567,
        max: 2.08567,
        max_speed: 8.26797,
    },
    JointSpec {
        joint: Joint::RShoulderRoll,
        min: -1.32645,
        max: 0.314159,
        max_speed: 7.19407,
    },
    JointSpec {
        joint: Joint::RElbowYaw,
        min: -2.08567,
        max: 2.08567,
        max_speed: 8.26797,
    },
    JointSpec {
        joint: Joint::RElbowRoll,
        min: 0.0349066,
        max: 1.54462,
        max_speed: 7.19407,
    },
    JointSpec {
        joint: Joint::RWristYaw,
        min: -1.82387,
        max: 1.82387,
        max_speed: 24.6229,
    },
];

/// The joints the paper's learned models use; RWristYaw stays where it is.
pub const LEARNED_JOINTS: [Joint; 4] = [
    Joint::RShoulderPitch,
    Joint::RShoulderRoll,
    Joint::RElbowYaw,
    Joint::RElbowRoll,
];

impl Joint {
    pub const ALL: [Joint; 5] = [
        Joint::RShoulderPitch,
        Joint::RShoulderRoll,
        Joint::RElbowYaw,
        Joint::RElbowRoll,
        Joint::RWristYaw,
    ];

    /// Position in the chain (0 = RShoulderPitch).
    pub const fn index(self) -> usize {
        self as usize
    }

    /// NAOqi's name for the joint.
    pub const fn name(self) -> &'static str {
        match self {
            Joint::RShoulderPitch => "RShoulderPitch",
            Joint::RShoulderRoll => "RShoulderRoll",
            Joint::RElbowYaw => "RElbowYaw",
            Joint::RElbowRoll => "RElbowRoll",
            Joint::RWristYaw => "RWristYaw",
        }
    }

    pub const fn spec(self) -> &'static JointSpec {
        &RIGHT_ARM[self as usize]
    }
}

impl fmt::Display for Joint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "unknown joint {0:?}: expected one of RShoulderPitch, RShoulderRoll, RElbowYaw, RElbowRoll, RWristYaw"
)]
pub struct UnknownJoint(pub String);

impl FromStr for Joint {
    type Err = UnknownJoint;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Joint::ALL
            .into_iter()
            .find(|j| j.name() == s)
            .ok_or_else(|| UnknownJoint(s.to_string()))
    }
}

/// The five right-arm joint angles in chain order, radians.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct JointAngles(pub [f64; 5]);

impl Index<Joint> for JointAngles {
    type Output = f64;
    fn index(&self, j: Joint) -> &f64 {
        &self.0[j.index()]
    }
}

impl IndexMut<Joint> for JointAngles {
    fn index_mut(&mut self, j: Joint) -> &mut f64 {
        &mut self.0[j.index()]
    }
}

/// Why a set of joint angles was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum JointRangeError {
    #[error("{joint} = {value} rad is not a finite number")]
    NotFinite { joint: Joint, value: f64 },
    #[error("{joint} = {value:.4} rad is outside its limits {min:.4} .. {max:.4} rad")]
    OutOfRange {
        joint: Joint,
        value: f64,
        min: f64,
        max: f64,
    },
}

/// Why a joint list failed to parse.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum JointListError {
    #[error("expected 5 comma-separated angles in radians (RShoulderPitch,RShoulderRoll,RElbowYaw,RElbowRoll,RWristYaw), got {0}")]
    Count(usize),
    #[error("angle {index} ({joint}) {text:?} is not a number")]
    NotANumber {
        index: usize,
        joint: Joint,
        text: String,
    },
}

impl JointAngles {
    /// The arm hanging down, elbow slightly bent: NAO's usual rest-like pose.
    pub const ZERO: JointAngles = JointAngles([0.0; 5]);

    /// Check every angle against the published limits shrunk by `margin` radians on each side.
    pub fn check_limits(&self, margin: f64) -> Result<(), JointRangeError> {
        for spec in RIGHT_ARM {
            let value = self[spec.joint];
            if !value.is_finite() {
                return Err(JointRangeError::NotFinite {
                    joint: spec.joint,
                    value,
                });
            }
            let (min, max) = (spec.min + margin, spec.max - margin);
            if value < min || value > max {
                return Err(JointRangeError::OutOfRange {
                    joint: spec.joint,
                    value,
                    min,
                    max,
                });
            }
        }
        Ok(())
    }

    /// Parse `a,b,c,d,e` (radians, chain order).
    pub fn parse_list(text: &str) -> Result<JointAngles, JointListError> {
        let parts: Vec<&str> = text.split(',').map(str::trim).collect();
        if parts.len() != 5 {
            return Err(JointListError::Count(parts.len()));
        }
        let mut out = [0.0; 5];
        for (i, p) in parts.iter().enumerate() {
            out[i] = p.parse::<f64>().map_err(|_| JointListError::NotANumber {
                index: i + 1,
                joint: Joint::ALL[i],
                text: p.to_string(),
            })?;
        }
        Ok(JointAngles(out))
    }

    /// `a,b,c,d,e`, the form [`JointAngles::parse_list`] reads.
    pub fn to_list(&self) -> String {
        self.0
            .iter()
            .map(|v| format!("{v}"))
            .collect::<Vec<_>>()
            .join(",")
    }
}

/// The rest pose: arm down along the body, elbow slightly bent, inside every margin.
pub const REST_POSE: JointAngles = JointAngles([1.4, -0.15, 1.2, 0.5, 0.0]);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_index_matches_chain_order() {
        for (i, j) in Joint::ALL.into_iter().enumerate() {
            assert_eq!(j.index(), i);
            assert_eq!(j.name().parse::<Joint>().unwrap(), j);
            assert_eq!(j.spec().joint, j);
        }
        assert!("LShoulderPitch".parse::<Joint>().is_err());
    }

    #[test]
    fn limits_name_the_joint_value_and_limit() {
        let mut a = JointAngles::ZERO;
        a[Joint::RElbowRoll] = 0.5;
        assert!(a.check_limits(0.0).is_ok());
        a[Joint::RShoulderRoll] = 0.5;
        let e = a.check_limits(0.0).unwrap_err().to_string();
        assert!(
            e.contains("RShoulderRoll") && e.contains("0.5000") && e.contains("0.3142"),
            "{e}"
        );
        a[Joint::RShoulderRoll] = f64::NAN;
        assert!(matches!(
            a.check_limits(0.0),
            Err(JointRangeError::NotFinite { .. })
        ));
    }

    #[test]
    fn list_parsing_reports_count_and_bad_entry() {
        assert_eq!(JointAngles::parse_list("0,0.1,0,0.5,0").unwrap().0[3], 0.5);
        assert_eq!(
            JointAngles::parse_list("0,0").unwrap_err(),
            JointListError::Count(2)
        );
        let e = JointAngles::parse_list("0,x,0,0,0").unwrap_err().to_string();
        assert!(e.contains("angle 2") && e.contains("RShoulderRoll"), "{e}");
    }
}
