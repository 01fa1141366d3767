//! The library's error: a kind a caller can act on ([`ErrorKind`]), the typed causes behind it
//! ([`Error::find`]), and a message that states each cause once, outermost first
//! (`context: cause`), as the `nbv` command prints it after `error:`.

use std::fmt;

/// What kind of failure an [`Error`] is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum ErrorKind {
    /// The command line did not parse (the message is clap's, usage included).
    Usage,
    /// A configuration, a planner's parameters or an option is not valid: the message names
    /// the field or the option, and [`Error::find`] gives a `ConfigError` with its path when
    /// there is one.
    InvalidInput,
    /// A file, a directory or a viewer could not be read, written or reached.
    Io,
    /// The simulation, an experiment or a driver from outside failed while running.
    Failed,
}

/// An error of this library.
pub struct Error {
    kind: ErrorKind,
    inner: anyhow::Error,
}

/// `Result` with this library's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// What kind of failure it is.
    pub fn kind(&self) -> ErrorKind {
        self.kind
    }

    /// The first cause of type `T` in its chain, outermost first: for example the
    /// `nbv_sim::ConfigError` that names a bad field's path, or the `std::io::Error` of a file.
    pub fn find<T: std::error::Error + Send + Sync + 'static>(&self) -> Option<&T> {
        self.inner.chain().find_map(|cause| {
            cause.downcast_ref::<T>().or_else(|| cause.downcast_ref::<Error>().and_then(|e| e.find::<T>()))
        })
    }

    /// The kind an error's chain shows: the kind of a library error inside it, else that of
    /// the first typed cause this library knows.
    fn kind_of(e: &anyhow::Error) -> ErrorKind {
        for cause in e.chain() {
            if let Some(lab) = cause.downcast_ref::<Error>() {
                return lab.kind;
            }
            if cause.is::<clap::Error>() {
                return ErrorKind::Usage;
            }
            if cause.is::<InvalidInput>()
                || cause.is::<nbv_sim::ConfigError>()
                || cause.is::<serde_json::Error>()
                || matches!(cause.downcast_ref::<nbv_sim::SimError>(), Some(nbv_sim::SimError::InvalidConfig(_)))
                || matches!(cause.downcast_ref::<nbv_core::CoreError>(), Some(nbv_core::CoreError::InvalidConfig(_)))
            {
                return ErrorKind::InvalidInput;
            }
            if cause.is::<std::io::Error>() || cause.is::<NotReached>() {
                return ErrorKind::Io;
            }
        }
        ErrorKind::Failed
    }
}

impl From<anyhow::Error> for Error {
    fn from(inner: anyhow::Error) -> Self {
        Self { kind: Self::kind_of(&inner), inner }
    }
}

impl From<clap::Error> for Error {
    fn from(e: clap::Error) -> Self {
        Self { kind: ErrorKind::Usage, inner: e.into() }
    }
}

// The message holds the whole chain, so `source` returns nothing: a caller printing the chain
// (`{:#}` of an `anyhow::Error` wrapping this one) states each cause once.
impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:#}", self.inner)
    }
}

impl fmt::Debug for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Error").field("kind", &self.kind).field("message", &self.to_string()).finish()
    }
}

impl std::error::Error for Error {}

/// A mistake in the input that no typed error describes (an option that needs another, a
/// value out of range), marked so that [`Error`] reports it as [`ErrorKind::InvalidInput`].
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub(crate) struct InvalidInput(pub(crate) String);

/// An [`ErrorKind::InvalidInput`] error with `message`, for `return Err(invalid_input(…))`.
pub fn invalid_input(message: impl fmt::Display) -> anyhow::Error {
    InvalidInput(message.to_string()).into()
}

/// Something outside (a viewer, an address) that did not answer, with no `io::Error` to say
/// so, marked so that [`Error`] reports it as [`ErrorKind::Io`].
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub(crate) struct NotReached(pub(crate) String);

/// An [`ErrorKind::Io`] error with `message`.
pub(crate) fn not_reached(message: impl fmt::Display) -> anyhow::Error {
    NotReached(message.to_string()).into()
}

#[cfg(test)]
mod tests {
    use super::*;
    use anyhow::Context as _;

    #[test]
    fn the_kind_comes_from_the_first_typed_cause_and_the_message_states_each_once() {
        let missing = std::fs::read("/nonexistent/nbv.json").context("cannot read /nonexistent/nbv.json");
        let e = Error::from(missing.unwrap_err());
        assert_eq!(e.kind(), ErrorKind::Io);
        assert!(e.find::<std::io::Error>().is_some());
        assert_eq!(e.to_string(), "cannot read /nonexistent/nbv.json: No such file or directory (os error 2)");
        assert!(std::error::Error::source(&e).is_none());

        let field = nbv_sim::ConfigError::new("robot.speed_fraction", "must lie in (0, 1]");
        let e = Error::from(anyhow::Error::new(field).context("the trial configuration is not valid"));
        assert_eq!(e.kind(), ErrorKind::InvalidInput);
        assert_eq!(e.find::<nbv_sim::ConfigError>().map(|c| c.field.as_str()), Some("robot.speed_fraction"));
        // Wrapped again (a library error inside an anyhow chain), it keeps its kind and causes.
        let again = Error::from(anyhow::Error::new(e).context("--config"));
        assert_eq!(again.kind(), ErrorKind::InvalidInput);
        assert!(again.find::<nbv_sim::ConfigError>().is_some());
        assert_eq!(
            again.to_string(),
            "--config: the trial configuration is not valid: robot.speed_fraction: must lie in (0, 1]"
        );

        assert_eq!(Error::from(invalid_input("--plant-mesh needs --scene plant")).kind(), ErrorKind::InvalidInput);
        assert_eq!(Error::from(anyhow::anyhow!("the viewer hung up")).kind(), ErrorKind::Failed);
    }
}
