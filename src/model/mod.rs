//! The networks: the DeepAVO pose network (`pose`).

pub mod pose;
mod tensors;

pub use tensors::{serialize, StoredDtype, TensorFile};
