pub mod eval;
pub mod gpu;
