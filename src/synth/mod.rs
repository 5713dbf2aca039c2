//! `focusreg synth`: a bin-picking scene simulator in pure Rust.
pub mod bin;
pub mod placement;
pub mod render;
pub mod scene;
pub mod shapes;
