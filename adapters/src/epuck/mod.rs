//! The E-puck2 over Wi-Fi.

pub mod protocol;
