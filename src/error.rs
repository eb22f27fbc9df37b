//! The crate's error type. Every failure a user can cause (bad file, bad shape, no GPU)
//! comes back as one of these with a message naming the file, tensor or frame involved.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(
        "no GPU adapter found{detail}: install a Vulkan driver; on Debian/Ubuntu \
         `apt-get install mesa-vulkan-drivers` gives lavapipe (a CPU Vulkan driver)"
    )]
    NoAdapter { detail: String },

    #[error("GPU device request failed on adapter '{adapter}': {message}")]
    DeviceRequest { adapter: String, message: String },

    #[error("GPU error: {0}")]
    Gpu(String),

    #[error("shader '{shader}' failed validation: {message}")]
    Shader { shader: String, message: String },

    #[error("{0}")]
    Shape(String),

    #[error("{path}: {message}")]
    File { path: PathBuf, message: String },

    #[error("weights {path}: {message}")]
    Weights { path: PathBuf, message: String },

    #[error("{0}")]
    Invalid(String),

    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), source }
    }
    pub fn file(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Error::File { path: path.into(), message: message.into() }
    }
    pub fn shape(message: impl Into<String>) -> Self {
        Error::Shape(message.into())
    }
}

/// Parses `name` as one of `T`'s CLI values, the error listing them all: the one spelling
/// of every choice is clap's.
pub fn parse_choice<T: clap::ValueEnum>(what: &str, name: &str) -> Result<T> {
    T::from_str(name, false).map_err(|_| {
        let names: Vec<String> = T::value_variants()
            .iter()
            .filter_map(|v| v.to_possible_value().map(|p| p.get_name().to_string()))
            .collect();
        Error::Invalid(format!("{what} '{name}': expected one of {}", names.join(", ")))
    })
}
