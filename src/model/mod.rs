//! The networks: the DeepAVO pose network (`pose`).

pub mod pose;
pub mod pwc;
mod tensors;

pub use tensors::{serialize, StoredDtype, TensorFile};
