//! Splitting PSS/E data lines into fields.
//!
//! PSS/E records are comma- or blank-separated. Strings are in single (or double) quotes and may
//! contain commas, blanks and slashes. Outside quotes a `/` starts a comment that runs to the end
//! of the line. Two commas with nothing between them leave the field empty, which means "use the
//! default" (PSS/E semantics), so empty fields are kept as such.

use crate::error::{CaseError, Location};

/// One field of a data line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field<'a> {
    /// The field text without quotes; empty for a defaulted field.
    pub text: &'a str,
    /// Whether the field was quoted.
    pub quoted: bool,
}

/// Splits one line into fields, appending to `out` (which is cleared first).
///
/// Returns whether the line held a `/` comment. An unterminated quote runs to the end of the line
/// (PSS/E itself is lenient here too).
pub fn split_fields<'a>(line: &'a str, out: &mut Vec<Field<'a>>) -> bool {
    out.clear();
    let bytes = line.as_bytes();
    let mut i = 0;
    // Whether a field has been produced since the last comma (or line start).
    let mut have_field = false;
    let mut had_comment = false;
    while i < bytes.len() {
        let c = bytes[i];
        match c {
            b' ' | b'\t' | b'\r' | b'\n' => i += 1,
            b',' => {
                if !have_field {
                    out.push(Field {
                        text: "",
                        quoted: false,
                    });
                }
                have_field = false;
                i += 1;
            }
            b'/' => {
                had_comment = true;
                break;
            }
            b'\'' | b'"' => {
                let start = i + 1;
                let end = line[start..]
                    .find(c as char)
                    .map_or(line.len(), |p| start + p);
                out.push(Field {
                    text: &line[start..end],
                    quoted: true,
                });
                have_field = true;
                i = (end + 1).min(line.len());
            }
            _ => {
                let start = i;
                while i < bytes.len()
                    && !matches!(bytes[i], b' ' | b'\t' | b'\r' | b'\n' | b',' | b'/')
                {
                    i += 1;
                }
                // Blank-separated fields: "1 2" is two fields, like "1,2".
                out.push(Field {
                    text: &line[start..i],
                    quoted: false,
                });
                have_field = true;
            }
        }
    }
    had_comment
}

/// The fields of one record line, with the context needed for good error messages.
#[derive(Debug)]
pub struct Record<'a, 'f> {
    fields: &'f [Field<'a>],
    at: Location,
    record: &'static str,
}

impl<'a, 'f> Record<'a, 'f> {
    /// Wraps the fields of the line `line` of `file`.
    pub fn new(fields: &'f [Field<'a>], file: &str, line: usize, record: &'static str) -> Self {
        Record {
            fields,
            at: Location {
                file: file.to_string(),
                line,
            },
            record,
        }
    }

    /// Number of fields present (including empty ones).
    pub fn len(&self) -> usize {
        self.fields.len()
    }

    /// Whether the line has no fields.
    pub fn is_empty(&self) -> bool {
        self.fields.is_empty()
    }

    /// The location, for errors raised by the caller.
    pub fn location(&self) -> &Location {
        &self.at
    }

    /// The record type name.
    pub fn record_name(&self) -> &'static str {
        self.record
    }

    fn field(&self, idx: usize) -> Option<&Field<'a>> {
        self.fields
            .get(idx)
            .filter(|f| !f.text.is_empty() || f.quoted)
    }

    fn missing(&self, name: &'static str) -> CaseError {
        CaseError::MissingField {
            at: self.at.clone(),
            record: self.record,
            field: name,
            n_fields: self.fields.len(),
        }
    }

    /// Builds a field error for `name` with the given expectation and found text.
    pub fn error(&self, name: &'static str, expected: impl Into<String>, found: &str) -> CaseError {
        CaseError::Field {
            at: self.at.clone(),
            record: self.record,
            field: name,
            expected: expected.into(),
            found: found.to_string(),
        }
    }

    /// A required floating-point field.
    pub fn float(&self, idx: usize, name: &'static str) -> Result<f64, CaseError> {
        match self.field(idx) {
            Some(f) => parse_float(f.text).ok_or_else(|| self.error(name, "a number", f.text)),
            None => Err(self.missing(name)),
        }
    }

    /// An optional floating-point field: absent or empty gives `default`.
    pub fn float_or(&self, idx: usize, name: &'static str, default: f64) -> Result<f64, CaseError> {
        match self.field(idx) {
            Some(f) => parse_float(f.text).ok_or_else(|| self.error(name, "a number", f.text)),
            None => Ok(default),
        }
    }

    /// A required integer field. PSS/E writers sometimes print integers as `1.0`; those are
    /// accepted when the value is integral.
    pub fn int(&self, idx: usize, name: &'static str) -> Result<i64, CaseError> {
        match self.field(idx) {
            Some(f) => parse_int(f.text).ok_or_else(|| self.error(name, "an integer", f.text)),
            None => Err(self.missing(name)),
        }
    }

    /// An optional integer field.
    pub fn int_or(&self, idx: usize, name: &'static str, default: i64) -> Result<i64, CaseError> {
        match self.field(idx) {
            Some(f) => parse_int(f.text).ok_or_else(|| self.error(name, "an integer", f.text)),
            None => Ok(default),
        }
    }

    /// A required bus number (a positive integer below 1 000 000, as PSS/E allows).
    pub fn bus(&self, idx: usize, name: &'static str) -> Result<u32, CaseError> {
        let v = self.int(idx, name)?;
        if (1..=999_999).contains(&v) {
            Ok(v as u32)
        } else {
            Err(self.error(
                name,
                "a bus number between 1 and 999999",
                self.fields[idx].text,
            ))
        }
    }

    /// An optional bus number where 0 means "none".
    pub fn bus_or_zero(&self, idx: usize, name: &'static str) -> Result<u32, CaseError> {
        let v = self.int_or(idx, name, 0)?;
        if (0..=999_999).contains(&v) {
            Ok(v.unsigned_abs() as u32)
        } else {
            Err(self.error(
                name,
                "a bus number between 0 and 999999",
                self.fields[idx].text,
            ))
        }
    }

    /// A non-negative integer (area, zone, owner numbers...).
    pub fn uint_or(&self, idx: usize, name: &'static str, default: u32) -> Result<u32, CaseError> {
        let v = self.int_or(idx, name, default as i64)?;
        u32::try_from(v)
            .map_err(|_| self.error(name, "a non-negative integer", self.fields[idx].text))
    }

    /// An integer code restricted to `allowed`.
    pub fn code_or(
        &self,
        idx: usize,
        name: &'static str,
        default: i64,
        allowed: &[i64],
    ) -> Result<i64, CaseError> {
        let v = self.int_or(idx, name, default)?;
        if allowed.contains(&v) {
            Ok(v)
        } else {
            let list: Vec<String> = allowed.iter().map(|a| a.to_string()).collect();
            Err(self.error(
                name,
                format!("one of {}", list.join(", ")),
                self.fields[idx].text,
            ))
        }
    }

    /// A string field (quoted or not); absent gives `default`. Trailing blanks are trimmed, as
    /// PSS/E pads names and identifiers.
    pub fn string_or(&self, idx: usize, default: &str) -> String {
        match self.fields.get(idx) {
            Some(f) if !f.text.is_empty() || f.quoted => f.text.trim().to_string(),
            _ => default.to_string(),
        }
    }

    /// Raw text of a field, for messages.
    pub fn text(&self, idx: usize) -> &'a str {
        self.fields.get(idx).map_or("", |f| f.text)
    }
}

/// Parses a float the way PSS/E files write them (`1.0`, `-.5`, `1e-3`, `1.D-3`).
pub fn parse_float(text: &str) -> Option<f64> {
    let t = text.trim();
    if t.is_empty() {
        return None;
    }
    let v = match t.parse::<f64>() {
        Ok(v) => v,
        // Fortran-style exponent.
        Err(_) if t.contains(['d', 'D']) => t.replace(['d', 'D'], "e").parse::<f64>().ok()?,
        Err(_) => return None,
    };
    // `inf` and `nan` parse in Rust but are never valid case data.
    v.is_finite().then_some(v)
}

/// Parses an integer, accepting integral floats such as `1.0` or `1.`.
pub fn parse_int(text: &str) -> Option<i64> {
    let t = text.trim();
    if let Ok(v) = t.parse::<i64>() {
        return Some(v);
    }
    let v = parse_float(t)?;
    (v.fract() == 0.0 && v.abs() < 1e15).then_some(v as i64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn split(line: &str) -> Vec<(String, bool)> {
        let mut out = Vec::new();
        split_fields(line, &mut out);
        out.iter().map(|f| (f.text.to_string(), f.quoted)).collect()
    }

    #[test]
    fn commas_blanks_quotes_and_comments() {
        assert_eq!(
            split("  1,'A, B / C ', 115.0 2 / comment, 'x'"),
            vec![
                ("1".into(), false),
                ("A, B / C ".into(), true),
                ("115.0".into(), false),
                ("2".into(), false)
            ]
        );
    }

    #[test]
    fn empty_fields_are_kept() {
        assert_eq!(
            split("1,,3 ,  ,5"),
            vec![
                ("1".into(), false),
                ("".into(), false),
                ("3".into(), false),
                ("".into(), false),
                ("5".into(), false)
            ]
        );
        assert_eq!(split(",2"), vec![("".into(), false), ("2".into(), false)]);
    }

    #[test]
    fn numbers() {
        assert_eq!(parse_float("-.5"), Some(-0.5));
        assert_eq!(parse_float("1.5D-3"), Some(1.5e-3));
        assert_eq!(parse_float("1.0.0"), None);
        assert_eq!(parse_float("nan"), None);
        assert_eq!(parse_int("3.0"), Some(3));
        assert_eq!(parse_int("3.5"), None);
    }
}
