pub mod eval;
pub mod flow;
pub mod gpu;
pub mod pose;
pub mod synth;
