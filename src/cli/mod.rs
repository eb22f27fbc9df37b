pub mod eval;
pub mod gpu;
pub mod pose;
