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

impl CaseError {
    /// The message without any text taken from the file: the found value of a field, a
    /// reference's details and a model's name are left out; the file's name, the line, the
    /// record, the field and what was expected stay. For a file read on someone else's behalf
    /// (a coordinator reading a data file a job names), whose content must not travel back in
    /// an error.
    pub fn redacted(&self) -> String {
        match self {
            CaseError::Field {
                at,
                record,
                field,
                expected,
                ..
            } => format!("{at}: {record} record: field {field} expected {expected}"),
            CaseError::UnsupportedVersion { at, .. } => {
                format!("{at}: case identification record: field REV expected one of 30, 33")
            }
            CaseError::Reference { at, record, .. } => {
                format!("{at}: {record} record: refers to something not defined, or repeats a key")
            }
            CaseError::UnknownModel { at, .. } => format!("{at}: unknown dynamic model"),
            CaseError::MissingField { .. }
            | CaseError::UnexpectedEof { .. }
            | CaseError::Io { .. } => self.to_string(),
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::case::dyr::{read_dyr, DyrOptions};
    use crate::case::raw::read_raw;

    #[test]
    fn a_redacted_error_keeps_the_place_and_drops_the_file_text() {
        let secret = "root:$6$s3cr3t:19000:0:99999:7:::";
        let e = read_raw(&format!("{secret}\n"), "shadow").unwrap_err();
        assert!(e.to_string().contains("s3cr3t"), "{e}");
        let r = e.redacted();
        assert!(r.starts_with("shadow:1: "), "{r}");
        assert!(!r.contains("s3cr3t") && !r.contains("root"), "{r}");
        let e = read_dyr(
            &format!("1 '{secret}' 1 /\n"),
            "x.dyr",
            DyrOptions::default(),
        )
        .unwrap_err();
        // The reader upper-cases model names.
        assert!(e.to_string().to_lowercase().contains("s3cr3t"), "{e}");
        let r = e.redacted();
        assert!(r.starts_with("x.dyr:1: "), "{r}");
        assert!(!r.to_lowercase().contains("s3cr3t"), "{r}");
    }
}
