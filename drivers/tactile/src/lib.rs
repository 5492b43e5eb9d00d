//! MPR121 tactile board and pump over a serial port: the framed protocol of docs/tactile-protocol.md
//! ([`protocol`]) and the host side ([`board`]): a [`SerialTactile`] and a [`SerialGripper`] sharing one
//! link thread that handshakes, detects a silent or unplugged board, reconnects, and puts the pump in its
//! safe state when the link is lost.

pub mod board;
pub mod protocol;

pub use board::{
    BoardConfig, LinkLossAction, LinkSnapshot, LinkStats, SerialGripper, SerialTactile, TactileBoard,
    TactileError,
};
