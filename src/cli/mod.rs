pub mod eval;
pub mod features;
pub mod flow;
pub mod gpu;
pub mod pose;
pub mod run;
pub mod synth;
