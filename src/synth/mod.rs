//! `focusreg synth`: a bin-picking scene simulator in pure Rust.
pub mod shapes;
