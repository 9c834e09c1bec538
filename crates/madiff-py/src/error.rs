//! One error type for every binding: the library's message, unchanged, and the kind of failure
//! that chooses the Python exception (`madiff.MadiffError` and its subclasses).

use std::fmt;

/// What kind of failure an error is; each kind is one Python exception class.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorKind {
    /// Bad input: a wrong shape or dtype, a NaN, an unknown name, a malformed file
    /// (`madiff.InvalidInputError`).
    InvalidInput,
    /// An invalid experiment configuration (`madiff.ConfigError`, an `InvalidInputError`).
    Config,
    /// A file that cannot be read or written (`madiff.MadiffIOError`).
    Io,
    /// The network or a checkpoint failed (`madiff.ModelError`).
    Model,
    /// Training diverged (`madiff.TrainingError`).
    Training,
    /// A downloaded asset is missing: ONNX Runtime, a hand model, ffmpeg (`madiff.AssetError`).
    Asset,
    /// A bug: a panic caught at the boundary (`madiff.InternalError`).
    Internal,
}

/// A failure of a binding call.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BindError {
    /// Which exception it becomes.
    pub kind: ErrorKind,
    /// The message, as the CLI prints it.
    pub message: String,
}

/// The result of a binding call.
pub type Result<T> = std::result::Result<T, BindError>;

impl BindError {
    /// An error of `kind` with `message`.
    pub fn new(kind: ErrorKind, message: impl Into<String>) -> Self {
        Self { kind, message: message.into() }
    }

    /// Bad input in `field`: `message`.
    pub fn input(field: &str, message: impl fmt::Display) -> Self {
        Self::new(ErrorKind::InvalidInput, format!("{field}: {message}"))
    }
}

impl fmt::Display for BindError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for BindError {}

fn kind_of_model(e: &madiff_model::Error) -> ErrorKind {
    match e {
        madiff_model::Error::Io { .. } => ErrorKind::Io,
        madiff_model::Error::Input { .. } => ErrorKind::InvalidInput,
        _ => ErrorKind::Model,
    }
}

fn kind_of_data(e: &madiff_data::DataError) -> ErrorKind {
    match e {
        madiff_data::DataError::Io { .. } | madiff_data::DataError::Missing { .. } => ErrorKind::Io,
        _ => ErrorKind::InvalidInput,
    }
}

fn kind_of_geometry(e: &madiff_geometry::GeometryError) -> ErrorKind {
    use madiff_geometry::GeometryError as G;
    match e {
        G::Io { .. } => ErrorKind::Io,
        G::FfmpegMissing { .. } => ErrorKind::Asset,
        _ => ErrorKind::InvalidInput,
    }
}

fn kind_of_vision(e: &madiff_vision::VisionError) -> ErrorKind {
    use madiff_vision::VisionError as V;
    match e {
        V::RuntimeMissing | V::RuntimeLoad { .. } | V::ModelMissing { .. } => ErrorKind::Asset,
        V::Frame { .. } => ErrorKind::InvalidInput,
        _ => ErrorKind::Model,
    }
}

impl From<madiff_experiment::TrainError> for BindError {
    fn from(e: madiff_experiment::TrainError) -> Self {
        use madiff_experiment::TrainError as T;
        let kind = match &e {
            T::Config(_) => ErrorKind::Config,
            T::Input { .. } => ErrorKind::InvalidInput,
            T::Diverged { .. } => ErrorKind::Training,
            T::Io { .. } => ErrorKind::Io,
            T::Model(m) => kind_of_model(m),
            T::Candle(_) => ErrorKind::Model,
            T::Data(d) => kind_of_data(d),
            T::Geometry(g) => kind_of_geometry(g),
            T::Vision(v) => kind_of_vision(v),
        };
        Self::new(kind, e.to_string())
    }
}

impl From<madiff_model::Error> for BindError {
    fn from(e: madiff_model::Error) -> Self {
        Self::new(kind_of_model(&e), e.to_string())
    }
}

impl From<madiff_data::DataError> for BindError {
    fn from(e: madiff_data::DataError) -> Self {
        Self::new(kind_of_data(&e), e.to_string())
    }
}

impl From<madiff_geometry::GeometryError> for BindError {
    fn from(e: madiff_geometry::GeometryError) -> Self {
        Self::new(kind_of_geometry(&e), e.to_string())
    }
}

impl From<madiff_vision::VisionError> for BindError {
    fn from(e: madiff_vision::VisionError) -> Self {
        Self::new(kind_of_vision(&e), e.to_string())
    }
}

impl From<madiff_eval::EvalError> for BindError {
    fn from(e: madiff_eval::EvalError) -> Self {
        Self::new(ErrorKind::InvalidInput, e.to_string())
    }
}

impl From<madiff_synth::SynthError> for BindError {
    fn from(e: madiff_synth::SynthError) -> Self {
        let kind = match &e {
            madiff_synth::SynthError::Config(_) => ErrorKind::Config,
            madiff_synth::SynthError::Io { .. } => ErrorKind::Io,
            _ => ErrorKind::InvalidInput,
        };
        Self::new(kind, e.to_string())
    }
}

impl From<candle_core::Error> for BindError {
    fn from(e: candle_core::Error) -> Self {
        Self::new(ErrorKind::Model, e.to_string())
    }
}

/// Runs `f`, turning a panic into an [`ErrorKind::Internal`] error (the interpreter must never
/// abort on a bug in the library).
pub fn guarded<T>(what: &str, f: impl FnOnce() -> Result<T>) -> Result<T> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(payload) => {
            let msg = payload
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            Err(BindError::new(
                ErrorKind::Internal,
                format!("{what}: internal error (a bug in madiff): {msg}"),
            ))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn panics_become_internal_errors() {
        let e = guarded("forecast", || -> Result<()> { panic!("boom") }).unwrap_err();
        assert_eq!(e.kind, ErrorKind::Internal);
        assert!(e.message.contains("forecast") && e.message.contains("boom"), "{}", e.message);
    }

    #[test]
    fn train_errors_keep_their_message_and_kind() {
        let e: BindError = madiff_experiment::TrainError::input("clip.json", "points", "bad").into();
        assert_eq!(e.kind, ErrorKind::InvalidInput);
        assert_eq!(e.message, "clip.json: points: bad");
        let e: BindError =
            madiff_experiment::TrainError::config("a.toml", "optim.lr", "must be positive").into();
        assert_eq!(e.kind, ErrorKind::Config);
        assert!(e.message.contains("a.toml") && e.message.contains("optim.lr"), "{}", e.message);
    }
}
