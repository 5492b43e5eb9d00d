//! NAO right arm over NAOqi's qi messaging protocol.
//!
//! - [`message`]: the 28-byte header and framing, with a payload size cap.
//! - [`signature`] and [`value`]: the type signatures and the value codec they drive.
//! - [`client`]: a session (connect, authenticate, ServiceDirectory lookup, metaObject, calls with
//!   timeouts and cancellation).
//! - [`transport`]: plain TCP or TLS (`tcps://`, NAOqi 2.9) under the session, with the robot's
//!   self-signed certificate pinned or, on an explicit option only, accepted whatever it is.
//! - [`arm`]: [`NaoArm`], the engine's `Arm` for the right arm over ALMotion.

pub mod arm;
pub mod client;
pub mod message;
pub mod realtime;
pub mod signature;
pub mod transport;
pub mod value;

pub use arm::{NaoArm, NaoConfig, NaoError, MAX_COMMANDS_IN_FLIGHT};
pub use client::{ClientError, ConnectOptions, Credentials, Endpoint, Session};
pub use transport::{TlsError, TlsTrust};
