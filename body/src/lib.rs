//! NAO's right arm from its published link dimensions (shared/reference: Aldebaran's H25 pages and the
//! `nao_description` URDF): forward kinematics of the hand, the hand cube and the gripper centre, and
//! the self-collision body model the safety layer checks every command against.
//!
//! Who may use it: the safety decorators (a real robot must not hit itself), the simulator (its world),
//! the evaluations (ground truth) and displays. No learner: the method learns the arm's inverse model
//! from the camera, with no kinematic model, so the engine's crate does not depend on this one and the
//! compiler holds that.

pub mod collision;
pub mod kinematics;
