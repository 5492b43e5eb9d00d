//! The embedded NAO simulator: the default whenever no device is named.
