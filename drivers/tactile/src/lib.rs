//! MPR121 tactile board and pump over a serial port.
