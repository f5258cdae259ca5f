//! Errors for case input: every one names the file, the line, the record type and the field.

use std::fmt;

/// Where in a case file something went wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Location {
    /// File name as given by the caller (usually the path's last component).
    pub file: String,
    /// 1-based line number.
    pub line: usize,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}", self.file, self.line)
    }
}

/// An error while reading a PSS/E RAW or DYR file.
///
/// The `Display` form is meant for users: `ieee300.raw:412: branch record: field X expected a
/// number, got "1.0.0"`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CaseError {
    /// A field could not be read as the expected type or value.
    #[error("{at}: {record} record: field {field} expected {expected}, got \"{found}\"")]
    Field {
        /// Where.
        at: Location,
        /// Record type, e.g. `branch`.
        record: &'static str,
        /// PSS/E field name, e.g. `X`.
        field: &'static str,
        /// What was expected, e.g. `a number`.
        expected: String,
        /// The text that was found.
        found: String,
    },
    /// A required field is absent (the record ended early).
    #[error(
        "{at}: {record} record: field {field} is missing (the record ends after {n_fields} fields)"
    )]
    MissingField {
        /// Where.
        at: Location,
        /// Record type.
        record: &'static str,
        /// PSS/E field name.
        field: &'static str,
        /// How many fields the record had.
        n_fields: usize,
    },
    /// The file ended inside a block or a multi-line record.
    #[error("{at}: unexpected end of file in {record} data ({what})")]
    UnexpectedEof {
        /// Where (the last line of the file).
        at: Location,
        /// Record type or block being read.
        record: &'static str,
        /// What was still expected.
        what: String,
    },
    /// The case header names a RAW version this reader does not support.
    #[error("{at}: case identification record: field REV expected one of 30, 33, got \"{found}\"")]
    UnsupportedVersion {
        /// Where.
        at: Location,
        /// The version text.
        found: String,
    },
    /// A record refers to something that does not exist or repeats a key.
    #[error("{at}: {record} record: {message}")]
    Reference {
        /// Where.
        at: Location,
        /// Record type.
        record: &'static str,
        /// What is wrong, e.g. `bus 99 is not defined`.
        message: String,
    },
    /// The file could not be read at all.
    #[error("{file}: cannot read: {message}")]
    Io {
        /// The path.
        file: String,
        /// The operating-system error.
        message: String,
    },
    /// An unknown dynamic model name (DYR) that the caller did not ask to skip.
    #[error(
        "{at}: unknown dynamic model \"{model}\" (pass skip_unknown to skip it with a warning)"
    )]
    UnknownModel {
        /// Where.
        at: Location,
        /// The model name.
        model: String,
    },
}

impl CaseError {
    /// The location of the error (`None` for I/O errors).
    pub fn location(&self) -> Option<&Location> {
        match self {
            CaseError::Io { .. } => None,
            CaseError::Field { at, .. }
            | CaseError::MissingField { at, .. }
            | CaseError::UnexpectedEof { at, .. }
            | CaseError::UnsupportedVersion { at, .. }
            | CaseError::Reference { at, .. }
            | CaseError::UnknownModel { at, .. } => Some(at),
        }
    }
}
