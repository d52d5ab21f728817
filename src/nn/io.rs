//! Safetensors files of named tensors, each with a `sha256sum`-style sidecar
//! `<file>.sha256` (`"<hex>  <file name>\n"`). Names follow PyTorch so that
//! `torch.nn.Linear` weights load directly (`actor.0.weight` [out, in],
//! `actor.0.bias`, ..., `std`, `obs_mean`, `obs_var`). Loading checks the
//! sidecar first, then names and shapes, and every failure is an error that
//! names the file (never a panic). Writes are atomic: temp file + rename,
//! data before sidecar.
//!
//! The header is deterministic: safetensors orders tensors by dtype then
//! name, and writes a `__metadata__` of one entry as given; a second entry
//! (`agmr_json`, the same metadata as JSON, see [`super::json`]) we splice in
//! ourselves right after the first, because safetensors takes the metadata
//! as a `HashMap` and would order two entries at random. So equal contents
//! give equal bytes and equal hashes.

use super::mlp::Param;
use crate::fsio::{MAX_SIDECAR_BYTES, MAX_TENSORS_BYTES};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// Why a file (of tensors, or any other the program reads or writes) could
/// not be read or written; every case names the file.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// A read refused or failed at [`crate::fsio`], the door every read
    /// goes through (no regular file, past its bound, an I/O error).
    #[error(transparent)]
    Read(#[from] crate::fsio::ReadError),
    /// An I/O operation on one path failed.
    #[error("cannot {op} {}", path.display())]
    Io {
        /// What failed: "read", "create", "write", "sync", "list", ...
        op: &'static str,
        /// The file or folder operated on.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// An operation from one path to another failed.
    #[error("cannot {op} {} to {}", from.display(), to.display())]
    Transfer {
        /// What failed: "rename", "move", "copy".
        op: &'static str,
        /// The source path.
        from: PathBuf,
        /// The destination path.
        to: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A RON file of this program's that does not parse as what it should hold.
    #[error("bad {}", path.display())]
    Parse {
        /// The RON file.
        path: PathBuf,
        /// The parser's error, with its line and column.
        // Boxed, as every large cause, to keep the error small to return.
        #[source]
        source: Box<ron::error::SpannedError>,
    },
    /// The `.sha256` sidecar of a file of tensors cannot be read (a file
    /// is only loaded after its checksum is checked).
    #[error("cannot check {} against its checksum file", path.display())]
    NoSidecar {
        /// The sidecar, `<path>.sha256`.
        sidecar: PathBuf,
        /// The file of tensors it belongs to.
        path: PathBuf,
        /// Why: missing, no regular file, too large, ...
        #[source]
        source: crate::fsio::ReadError,
    },
    /// The bytes do not match the sidecar: a damaged or edited file.
    #[error("{} is corrupt or was changed: its sha256 is {got}, but {} says {want}", path.display(), sidecar.display())]
    Corrupt {
        /// The file of tensors.
        path: PathBuf,
        /// Its sidecar, `<path>.sha256`.
        sidecar: PathBuf,
        /// The sha256 of the bytes read (hex).
        got: String,
        /// The sha256 the sidecar gives (hex).
        want: String,
    },
    /// The bytes (which match their sidecar) do not parse as safetensors.
    #[error("{} is not a valid safetensors file: {detail}", path.display())]
    NotSafetensors {
        /// The file.
        path: PathBuf,
        /// The safetensors parser's error.
        detail: String,
    },
    /// The safetensors header (its metadata) does not parse.
    #[error("{}: bad header: {detail}", path.display())]
    BadHeader {
        /// The file.
        path: PathBuf,
        /// The safetensors parser's error.
        detail: String,
    },
    /// A tensor of an element type other than F32, F64 or U32.
    #[error("{}: tensor {name} has unsupported dtype {dtype}", path.display())]
    Dtype {
        /// The file.
        path: PathBuf,
        /// The tensor's name.
        name: String,
        /// Its element type, as safetensors names it.
        dtype: String,
    },
    /// A tensor the reader needs is not in the file.
    #[error("{}: no tensor named {name}", path.display())]
    Missing {
        /// The file.
        path: PathBuf,
        /// The tensor's name (PyTorch's, e.g. `actor.0.weight`).
        name: String,
    },
    /// A tensor of the wrong shape (a network of other sizes, say).
    #[error("{}: tensor {name} has shape {got:?}, expected {want:?}", path.display())]
    Shape {
        /// The file.
        path: PathBuf,
        /// The tensor's name.
        name: String,
        /// Its shape in the file.
        got: Vec<usize>,
        /// The shape the reader needs.
        want: Vec<usize>,
    },
    /// A tensor of another element type than the reader needs.
    #[error("{}: tensor {name} is not {want}", path.display())]
    Type {
        /// The file.
        path: PathBuf,
        /// The tensor's name.
        name: String,
        /// The element type needed: "F32" or "F64".
        want: &'static str,
    },
    /// A tensor to save whose value count is not the product of its shape.
    #[error("tensor {name} has {len} values but shape {shape:?}")]
    Length {
        /// The tensor's name.
        name: String,
        /// Its value count.
        len: usize,
        /// Its declared shape.
        shape: Vec<usize>,
    },
    /// A readable file of tensors, but not of the kind asked for: its
    /// metadata is missing or another part's (a victim file given as an
    /// attack's network, say).
    #[error("{}: not {expected} ({why})", path.display())]
    NotOfKind {
        /// The file.
        path: PathBuf,
        /// What the reader wanted, e.g. "a robust Sarsa file".
        expected: &'static str,
        /// What is missing or different.
        why: String,
    },
    /// The safetensors library refused the tensors; the text is its error.
    #[error("safetensors serialisation failed: {0}")]
    Serialise(String),
    /// The RON metadata to save does not translate to JSON.
    #[error("the metadata does not translate to JSON")]
    MetaJson(#[source] super::json::JsonError),
    /// Serialising the tensors of a file to save failed.
    #[error("while saving {}", path.display())]
    Saving {
        /// The file that was being saved (nothing was written).
        path: PathBuf,
        /// Why the tensors could not be serialised.
        #[source]
        source: Box<FileError>,
    },
}

type Result<T> = std::result::Result<T, FileError>;

impl FileError {
    /// The [`FileError::Io`] of `op` on `path`, for `map_err`.
    pub(crate) fn io(op: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> FileError {
        let path = path.to_path_buf();
        move |source| FileError::Io { op, path, source }
    }

    /// The [`FileError::Transfer`] of `op` from `from` to `to`, for `map_err`.
    pub(crate) fn transfer(op: &'static str, from: &Path, to: &Path) -> impl FnOnce(std::io::Error) -> FileError {
        let (from, to) = (from.to_path_buf(), to.to_path_buf());
        move |source| FileError::Transfer { op, from, to, source }
    }

    /// The [`FileError::Parse`] of `path`, for `map_err`.
    pub(crate) fn parse(path: &Path) -> impl FnOnce(ron::error::SpannedError) -> FileError {
        let path = path.to_path_buf();
        move |source| FileError::Parse { path, source: Box::new(source) }
    }
}

/// Tensor data of the element types we store (U32: indices of records).
#[derive(Clone, Debug, PartialEq)]
pub enum Data {
    /// 32-bit floats (network parameters, PyTorch's normaliser copy).
    F32(Vec<f32>),
    /// 64-bit floats (the exact normaliser statistics).
    F64(Vec<f64>),
    /// 32-bit unsigned integers (episode and step indices of records).
    U32(Vec<u32>),
}

/// One named tensor.
#[derive(Clone, Debug, PartialEq)]
pub struct Named {
    /// The tensor's name in the file (PyTorch's, e.g. `actor.0.weight`).
    pub(crate) name: String,
    /// Its shape, row-major (e.g. [out, in] for a weight).
    pub(crate) shape: Vec<usize>,
    /// Its values, flat in row-major order.
    pub data: Data,
}

impl Named {
    /// An f32 tensor (values row-major).
    pub fn f32(name: impl Into<String>, shape: Vec<usize>, v: Vec<f32>) -> Self {
        Named { name: name.into(), shape, data: Data::F32(v) }
    }
    /// An f64 tensor (values row-major).
    pub(crate) fn f64(name: impl Into<String>, shape: Vec<usize>, v: Vec<f64>) -> Self {
        Named { name: name.into(), shape, data: Data::F64(v) }
    }
    /// A u32 tensor (values row-major).
    pub(crate) fn u32(name: impl Into<String>, shape: Vec<usize>, v: Vec<u32>) -> Self {
        Named { name: name.into(), shape, data: Data::U32(v) }
    }
    /// The f32 tensor of a network parameter, under its name and shape.
    pub(crate) fn from_param(p: &Param) -> Self {
        Named::f32(p.name.clone(), p.shape.clone(), p.values())
    }
}

/// A loaded file: tensors by name and the metadata strings, if any.
#[derive(Clone, Debug, Default)]
pub struct Loaded {
    /// The file it was read from (named in errors).
    pub(crate) path: PathBuf,
    /// Every tensor of the file, by name.
    pub tensors: BTreeMap<String, Named>,
    /// The `agmr` entry of the header's `__metadata__` (RON), if any.
    pub meta: Option<String>,
    /// The `agmr_json` entry (JSON), if any: records' metadata, and the
    /// JSON twin of `agmr` where the writer added one (every file since `stage::CODE_VERSION` 3).
    pub meta_json: Option<String>,
}

impl Loaded {
    /// The f32 tensor `name` with exactly `shape`.
    pub fn f32(&self, name: &str, shape: &[usize]) -> Result<&[f32]> {
        let t = self.get(name, shape)?;
        match &t.data {
            Data::F32(v) => Ok(v),
            _ => Err(FileError::Type { path: self.path.clone(), name: name.into(), want: "F32" }),
        }
    }
    /// The f64 tensor `name` with exactly `shape`.
    pub fn f64(&self, name: &str, shape: &[usize]) -> Result<&[f64]> {
        let t = self.get(name, shape)?;
        match &t.data {
            Data::F64(v) => Ok(v),
            _ => Err(FileError::Type { path: self.path.clone(), name: name.into(), want: "F64" }),
        }
    }
    fn get(&self, name: &str, shape: &[usize]) -> Result<&Named> {
        let t = self.tensors.get(name).ok_or_else(|| FileError::Missing { path: self.path.clone(), name: name.into() })?;
        if t.shape != shape {
            return Err(FileError::Shape { path: self.path.clone(), name: name.into(), got: t.shape.clone(), want: shape.to_vec() });
        }
        Ok(t)
    }
    /// Copies the values of every parameter from the tensor of the same name.
    pub fn into_params(&self, params: &mut [&mut Param]) -> Result<()> {
        for p in params.iter_mut() {
            let v = self.f32(&p.name, &p.shape)?.to_vec();
            p.set(&v);
        }
        Ok(())
    }
}

/// Path of the sidecar of `path`.
pub fn sha_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".sha256");
    PathBuf::from(s)
}

/// Writes `bytes` to `path` atomically (temp file in the same folder, fsync,
/// rename). Neither write follows a symbolic link: the temp file is created
/// new (a link in its place is removed, not written through), and the
/// rename replaces a link at `path` itself, never the file it points to.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    // Per process, so that two writers never share a temporary file.
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(format!(".tmp-{}", std::process::id()));
    let tmp = PathBuf::from(tmp);
    let _listed = crate::interrupt::list(&tmp);
    // A leftover of a killed writer that had this pid, or a planted link.
    let _ = std::fs::remove_file(&tmp);
    let create = std::fs::OpenOptions::new().write(true).create_new(true).open(&tmp);
    let written = create.map_err(FileError::io("create", &tmp)).and_then(|mut f| {
        f.write_all(bytes).map_err(FileError::io("write", &tmp))?;
        f.sync_all().map_err(FileError::io("sync", &tmp))
    });
    let placed = written.and_then(|()| std::fs::rename(&tmp, path).map_err(FileError::transfer("rename", &tmp, path)));
    if placed.is_err() {
        // A full disk, or a folder in the way, leaves no temporary file behind.
        let _ = std::fs::remove_file(&tmp);
    }
    placed
}

/// The bytes of a safetensors file holding `tensors` and the RON `meta`
/// with its JSON twin (`agmr_json`: what Python and jq read).
pub(crate) fn to_bytes(tensors: &[Named], meta: Option<&str>) -> Result<Vec<u8>> {
    to_bytes_with(tensors, meta, true)
}

/// [`to_bytes`], with the JSON twin of `meta` (`agmr_json`) or without.
pub(crate) fn to_bytes_with(tensors: &[Named], meta: Option<&str>, json: bool) -> Result<Vec<u8>> {
    match meta {
        None => serialise(tensors, &[]),
        Some(m) if json => serialise(tensors, &[("agmr", m), ("agmr_json", &super::json::from_ron(m).map_err(FileError::MetaJson)?)]),
        Some(m) => serialise(tensors, &[("agmr", m)]),
    }
}

/// The bytes of a safetensors file holding `tensors` and the metadata
/// entries `meta`, in their order.
fn serialise(tensors: &[Named], meta: &[(&str, &str)]) -> Result<Vec<u8>> {
    let mut raw: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::with_capacity(tensors.len());
    for t in tensors {
        let n: usize = t.shape.iter().product();
        let (dt, bytes, len) = match &t.data {
            Data::F32(v) => (Dtype::F32, v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>(), v.len()),
            Data::F64(v) => (Dtype::F64, v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>(), v.len()),
            Data::U32(v) => (Dtype::U32, v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>(), v.len()),
        };
        if n != len {
            return Err(FileError::Length { name: t.name.clone(), len, shape: t.shape.clone() });
        }
        raw.push((t.name.clone(), dt, t.shape.clone(), bytes));
    }
    let mut views = Vec::with_capacity(raw.len());
    for (name, dt, shape, bytes) in &raw {
        views.push((name.clone(), TensorView::new(*dt, shape.clone(), bytes).map_err(|e| FileError::Serialise(format!("{e:?}")))?));
    }
    let info = meta.first().map(|(k, v)| HashMap::from([(k.to_string(), v.to_string())]));
    let bytes = safetensors::serialize(views, &info).map_err(|e| FileError::Serialise(format!("{e:?}")))?;
    match meta {
        [] | [_] => Ok(bytes),
        [(k, v), rest @ ..] => splice(&bytes, k, v, rest),
    }
}

/// `bytes` (a safetensors file whose one metadata entry is `k: v`) with the
/// entries `rest` after that one, and the header padded again to 8 bytes as
/// safetensors pads it. The tensors' offsets count from the data's start,
/// so the data is unchanged.
fn splice(bytes: &[u8], k: &str, v: &str, rest: &[(&str, &str)]) -> Result<Vec<u8>> {
    let quoted = |s: &str| serde_json::Value::String(s.to_string()).to_string();
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    let header = std::str::from_utf8(&bytes[8..8 + n]).map_err(|e| FileError::Serialise(format!("header not UTF-8: {e}")))?;
    let first = format!("{{\"__metadata__\":{{{}:{}", quoted(k), quoted(v));
    let Some(tail) = header.strip_prefix(&first) else {
        return Err(FileError::Serialise("the safetensors header does not start with its metadata".into()));
    };
    let mut h = first;
    for (k, v) in rest {
        h.push_str(&format!(",{}:{}", quoted(k), quoted(v)));
    }
    h.push_str(tail.trim_end_matches(' '));
    h.push_str(&" ".repeat((8 - h.len() % 8) % 8));
    let mut out = Vec::with_capacity(8 + h.len() + bytes.len() - 8 - n);
    out.extend_from_slice(&(h.len() as u64).to_le_bytes());
    out.extend_from_slice(h.as_bytes());
    out.extend_from_slice(&bytes[8 + n..]);
    Ok(out)
}

/// Saves `tensors` with the JSON text `json` as their only metadata
/// (`agmr_json`: records, whose metadata no Rust type reads back).
pub(crate) fn save_json(path: &Path, tensors: &[Named], json: &str) -> Result<String> {
    let bytes =
        serialise(tensors, &[("agmr_json", json)]).map_err(|e| FileError::Saving { path: path.to_path_buf(), source: Box::new(e) })?;
    save_bytes(path, &bytes)
}

/// Saves `tensors` to `path` with its `.sha256` sidecar; returns the hex hash.
pub(crate) fn save(path: &Path, tensors: &[Named], meta: Option<&str>) -> Result<String> {
    let bytes = to_bytes(tensors, meta).map_err(|e| FileError::Saving { path: path.to_path_buf(), source: Box::new(e) })?;
    save_bytes(path, &bytes)
}

/// Writes a serialised file to `path` with its `.sha256` sidecar; returns the hex hash.
pub(crate) fn save_bytes(path: &Path, bytes: &[u8]) -> Result<String> {
    let hex = crate::hash::sha256_bytes(bytes);
    write_atomic(path, bytes)?;
    let fname = path.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    write_atomic(&sha_path(path), format!("{hex}  {fname}\n").as_bytes())?;
    Ok(hex)
}

/// Saves parameters (PyTorch names and shapes) plus `extra` tensors.
pub fn save_params(path: &Path, params: &[&Param], extra: &[Named]) -> Result<String> {
    let mut all: Vec<Named> = params.iter().map(|p| Named::from_param(p)).collect();
    all.extend_from_slice(extra);
    save(path, &all, None)
}

/// Loads `path`, checking it against its `.sha256` sidecar first.
pub fn load(path: &Path) -> Result<Loaded> {
    let sp = sha_path(path);
    let bytes = crate::fsio::read(path, MAX_TENSORS_BYTES, "file of tensors")?;
    // No hash covers the sidecar: a FIFO or a device there must not hang or
    // fill memory before the comparison says whether it holds.
    let side = crate::fsio::read_text(&sp, MAX_SIDECAR_BYTES, "checksum file").map_err(|source| FileError::NoSidecar {
        sidecar: sp.clone(),
        path: path.to_path_buf(),
        source,
    })?;
    let want = side.split_whitespace().next().unwrap_or("").to_ascii_lowercase();
    let got = crate::hash::sha256_bytes(&bytes);
    if want != got {
        return Err(FileError::Corrupt { path: path.to_path_buf(), sidecar: sp, got, want });
    }
    from_bytes(path, &bytes)
}

/// Parses safetensors bytes (`path` only names them in errors).
pub(crate) fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Loaded> {
    let st =
        SafeTensors::deserialize(bytes).map_err(|e| FileError::NotSafetensors { path: path.to_path_buf(), detail: format!("{e:?}") })?;
    let (_, md) =
        SafeTensors::read_metadata(bytes).map_err(|e| FileError::BadHeader { path: path.to_path_buf(), detail: format!("{e:?}") })?;
    let entry = |k: &str| md.metadata().as_ref().and_then(|m| m.get(k).cloned());
    let (meta, meta_json) = (entry("agmr"), entry("agmr_json"));
    let mut tensors = BTreeMap::new();
    for (name, view) in st.tensors() {
        let shape = view.shape().to_vec();
        let d = view.data();
        let data = match view.dtype() {
            Dtype::F32 => Data::F32(d.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect()),
            Dtype::F64 => Data::F64(d.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect()),
            Dtype::U32 => Data::U32(d.chunks_exact(4).map(|c| u32::from_le_bytes(c.try_into().unwrap())).collect()),
            other => return Err(FileError::Dtype { path: path.to_path_buf(), name, dtype: format!("{other:?}") }),
        };
        tensors.insert(name.clone(), Named { name, shape, data });
    }
    Ok(Loaded { path: path.to_path_buf(), tensors, meta, meta_json })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tensors() -> Vec<Named> {
        vec![
            Named::f32("b", vec![3], vec![1.0, -2.5, 3.0]),
            Named::f64("a", vec![2], vec![0.25, 1e-8]),
            Named::u32("c", vec![1, 2], vec![7, u32::MAX]),
        ]
    }

    /// The header's JSON text (padding trimmed).
    fn header(bytes: &[u8]) -> &str {
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        assert_eq!(n % 8, 0, "the header is not padded to 8 bytes");
        std::str::from_utf8(&bytes[8..8 + n]).unwrap().trim_end_matches(' ')
    }

    #[test]
    fn the_json_twin_follows_the_ron_in_a_fixed_place_and_leaves_the_data() {
        let meta = "(seed:18446744073709551615,p:inf,name:\"x\\\"y\",act:Mean)";
        let ron_only = to_bytes_with(&tensors(), Some(meta), false).unwrap();
        let both = to_bytes_with(&tensors(), Some(meta), true).unwrap();
        // Always the same bytes (a HashMap of two entries would not be).
        for _ in 0..8 {
            assert_eq!(to_bytes_with(&tensors(), Some(meta), true).unwrap(), both);
        }
        let json = super::super::json::from_ron(meta).unwrap();
        let quoted = |s: &str| serde_json::Value::String(s.into()).to_string();
        let want = format!("{{\"__metadata__\":{{\"agmr\":{},\"agmr_json\":{}}},", quoted(meta), quoted(&json));
        assert!(header(&both).starts_with(&want), "{}", header(&both));
        // Less that entry, the header is the RON-only file's; so is every data byte.
        assert_eq!(header(&both).replacen(&format!(",\"agmr_json\":{}", quoted(&json)), "", 1), header(&ron_only));
        let data = |b: &[u8]| b[8 + u64::from_le_bytes(b[..8].try_into().unwrap()) as usize..].to_vec();
        assert_eq!(data(&both), data(&ron_only));
        // safetensors reads it back, and so do we: the same tensors, both entries.
        let l = from_bytes(Path::new("t.safetensors"), &both).unwrap();
        let r = from_bytes(Path::new("t.safetensors"), &ron_only).unwrap();
        assert_eq!(l.tensors, r.tensors);
        assert_eq!((l.meta.as_deref(), l.meta_json.as_deref()), (Some(meta), Some(json.as_str())));
        assert_eq!((r.meta.as_deref(), r.meta_json), (Some(meta), None));
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!((v["seed"].as_u64(), v["p"].as_str(), v["name"].as_str()), (Some(u64::MAX), Some("inf"), Some("x\"y")));
    }

    #[test]
    fn every_header_length_pads_to_eight() {
        // Metadata of every length modulo 8, each read back whole.
        for k in 0..16 {
            let meta = format!("(s:\"{}\")", "a".repeat(k));
            let b = to_bytes_with(&tensors(), Some(&meta), true).unwrap();
            let l = from_bytes(Path::new("t.safetensors"), &b).unwrap();
            assert_eq!(l.meta.as_deref(), Some(meta.as_str()));
            assert_eq!(
                l.tensors,
                from_bytes(Path::new("t.safetensors"), &to_bytes_with(&tensors(), None, false).unwrap()).unwrap().tensors
            );
        }
    }

    #[test]
    fn json_only_files_and_untranslatable_metadata() {
        let b = serialise(&tensors(), &[("agmr_json", "{\"format\":\"agmr-records/2\"}")]).unwrap();
        let l = from_bytes(Path::new("r.safetensors"), &b).unwrap();
        assert_eq!((l.meta, l.meta_json.as_deref()), (None, Some("{\"format\":\"agmr-records/2\"}")));
        let e = to_bytes_with(&tensors(), Some("(a:1"), true).unwrap_err();
        assert!(matches!(e, FileError::MetaJson(super::super::json::JsonError { offset: 4, .. })), "{e:?}");
        // Without the twin any text is stored as given, as before.
        assert!(to_bytes_with(&tensors(), Some("(a:1"), false).is_ok());
    }
}
