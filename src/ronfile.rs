//! Reading RON data files (assets, specs) with errors that name the file, line
//! and column. Unknown fields are errors: every struct read through here uses
//! `#[serde(deny_unknown_fields)]`.

use serde::de::DeserializeOwned;
use std::fmt;
use std::path::{Path, PathBuf};

/// A problem with a data file, located as precisely as we can.
#[derive(Debug)]
pub struct DataError {
    /// The data file (as given, or a label such as `assets/anymal.ron (embedded)`).
    pub(crate) file: PathBuf,
    /// 1-based line and column, when known.
    pub(crate) pos: Option<(usize, usize)>,
    /// What is wrong, in words.
    pub(crate) msg: String,
}

impl fmt::Display for DataError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.pos {
            Some((l, c)) => write!(f, "{}:{l}:{c}: {}", self.file.display(), self.msg),
            None => write!(f, "{}: {}", self.file.display(), self.msg),
        }
    }
}

impl std::error::Error for DataError {}

/// A parsed data file: the value and its source text (to locate later errors).
pub(crate) struct Parsed<T> {
    /// The deserialised value.
    pub(crate) value: T,
    /// The file's text, kept to locate later errors ([`Parsed::error_at`]).
    pub(crate) text: String,
    /// The file it was read from.
    pub(crate) file: PathBuf,
}

impl<T> Parsed<T> {
    /// An error about the field at `path` (each key the first `key:` after
    /// the keys before it, in order), located at that field when it can be
    /// found.
    pub(crate) fn error_at(&self, path: &[&str], msg: impl Into<String>) -> DataError {
        DataError { file: self.file.clone(), pos: locate(&self.text, path), msg: msg.into() }
    }
}

/// Parses RON text read from `file`.
pub(crate) fn parse<T: DeserializeOwned>(file: &Path, text: String) -> Result<Parsed<T>, DataError> {
    match ron::from_str::<T>(&text) {
        Ok(value) => Ok(Parsed { value, text, file: file.to_path_buf() }),
        Err(e) => Err(DataError { file: file.to_path_buf(), pos: Some((e.position.line, e.position.col)), msg: e.code.to_string() }),
    }
}

/// The largest data file read (a spec is about 10 KB).
pub const MAX_DATA_BYTES: u64 = 1 << 20;

/// Reads a regular file of at most `max` bytes (a `what`, [`crate::fsio::read`]): a
/// device, a FIFO or a folder is refused before it is opened (reading
/// /dev/zero never ends, opening a FIFO blocks). The error says why, without
/// the file's name (the caller's error names it).
pub(crate) fn read_input(file: &Path, max: u64, what: &'static str) -> Result<Vec<u8>, String> {
    crate::fsio::read(file, max, what).map_err(|e| e.why())
}

/// Reads and parses a RON file (at most [`MAX_DATA_BYTES`], a regular file).
pub(crate) fn load<T: DeserializeOwned>(file: &Path) -> Result<Parsed<T>, DataError> {
    let err = |msg: String| DataError { file: file.to_path_buf(), pos: None, msg };
    let bytes = read_input(file, MAX_DATA_BYTES, "data file").map_err(err)?;
    let text = String::from_utf8(bytes).map_err(|e| err(format!("not UTF-8 text: {e}")))?;
    parse(file, text)
}

/// Line and column (1-based) of the field named by the last element of `path`,
/// searched for after each earlier element in turn (comments skipped).
pub(crate) fn locate(text: &str, path: &[&str]) -> Option<(usize, usize)> {
    let code = strip_comments(text);
    let mut from = 0;
    let mut at = None;
    for key in path {
        let (i, _) = find_key(&code[from..], key)?;
        at = Some(from + i);
        from += i + key.len();
    }
    let at = at?;
    let line = code[..at].matches('\n').count() + 1;
    let col = at - code[..at].rfind('\n').map_or(0, |p| p + 1) + 1;
    Some((line, col))
}

/// First occurrence of `key` as a whole identifier followed by `:` (or a
/// quoted map key followed by `:`).
fn find_key(code: &str, key: &str) -> Option<(usize, ())> {
    let bytes = code.as_bytes();
    let is_ident = |b: u8| b.is_ascii_alphanumeric() || b == b'_';
    let mut start = 0;
    while let Some(i) = code[start..].find(key) {
        let i = start + i;
        let end = i + key.len();
        let before_ok = i == 0 || !is_ident(bytes[i - 1]);
        let after = code[end..].trim_start();
        let after_ok = end >= bytes.len() || !is_ident(bytes[end]);
        if before_ok && after_ok && (after.starts_with(':') || after.starts_with("\":")) {
            return Some((i, ()));
        }
        start = end;
    }
    None
}

/// The text with `//` comments blanked out (same length, so offsets hold).
fn strip_comments(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for line in text.split_inclusive('\n') {
        match line.find("//") {
            Some(i) => {
                out.push_str(&line[..i]);
                out.extend(line[i..].chars().map(|c| if c == '\n' { '\n' } else { ' ' }));
            }
            None => out.push_str(line),
        }
    }
    out
}

/// Whether `n` is 0: for a setting not written at its default, so that
/// adding it leaves the text (and the keys) of what has it at 0 unchanged.
pub(crate) fn is_zero(n: &u32) -> bool {
    *n == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn locate_finds_nested_key() {
        let t = "A(\n  // mass: 3\n  b: B(mass: 1.0),\n  c: C(\n    mass: 2.0),\n)";
        assert_eq!(locate(t, &["b", "mass"]), Some((3, 8)));
        assert_eq!(locate(t, &["c", "mass"]), Some((5, 5)));
        assert_eq!(locate(t, &["nothing"]), None);
    }
}
