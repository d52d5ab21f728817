//! The one door for reading a file: only a regular file, and at most a
//! stated bound of bytes for its kind (each bound is listed with every
//! other size limit in `spec::limits`; this module depends on no other, so
//! that every layer may read through it).
//!
//! A path's type is checked before it is opened, since opening a FIFO blocks
//! until a writer comes and reading a device such as `/dev/zero` never ends;
//! the opened file is checked again (the same regular file, by device and
//! inode), so that a file swapped after the first check is refused too, and
//! the read stops one byte past the bound, so that a file that grows while
//! it is read (or a sparse one) costs no more than the bound. Every error
//! names the file, and the bound when it is the bound that was passed.

use std::io::Read;
use std::path::{Path, PathBuf};

/// The largest `.sha256` sidecar read: `"<64 hex digits>  <file name>\n"`,
/// a file name being at most 255 bytes.
pub const MAX_SIDECAR_BYTES: u64 = 4096;

/// The largest file that holds one name or id read (a training's
/// `ckpt/latest`, a Slurm stage's `<stage>.job`): a file name is at most
/// 255 bytes.
pub const MAX_NAME_BYTES: u64 = 4096;

/// The most of a log's end read to show it (a Slurm job's log, which its
/// training's progress lines can make long).
pub const MAX_LOG_TAIL_BYTES: u64 = 64 << 10;

/// The largest text file of the system read for a run's platform record
/// (`/proc/cpuinfo`, some 1 KB per core; `/etc/os-release`).
pub const MAX_SYSTEM_BYTES: u64 = 4 << 20;

/// The largest file of tensors read: above the largest checkpoint the size
/// limits allow (16 layers of 4096 in actor and critic, with Adam's two
/// moments: about 6 GB); a paper-scale one is about 0.5 MB.
pub const MAX_TENSORS_BYTES: u64 = 8 << 30;

/// The largest record of a run folder read (`manifest.ron`, `stage.ron`,
/// `plan.ron`, a table): a real one is a few KB.
pub const MAX_RECORD_BYTES: u64 = 16 << 20;

/// The largest evaluation summary read (`summary.ron`): about 150 bytes
/// per episode, more with diagnostics, and at most the 100,000 episodes the
/// limits allow, some 15 MB; a paper-scale one is about 10 KB.
pub const MAX_SUMMARY_BYTES: u64 = 256 << 20;

/// The largest CSV file read (a training log, an evaluation's records):
/// above a log of the most iterations or the records of the most stored
/// rollout steps the limits allow, each a line of about a kilobyte.
pub const MAX_CSV_BYTES: u64 = 4 << 30;

/// Why a file was not read; every case names the file.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The operating system could not stat, open or read it.
    #[error("cannot read {}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// Not a regular file: a folder, a FIFO, a device, a socket, or (where
    /// links are refused) a symbolic link.
    #[error("cannot read {}: it is {kind}, not a regular file", path.display())]
    NotFile {
        /// The path.
        path: PathBuf,
        /// What it is, e.g. "a FIFO".
        kind: &'static str,
    },
    /// More bytes than a file of its kind may have.
    #[error("cannot read {}: more than the {bound} bytes a {what} may have", path.display())]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// What kind of file was read, e.g. "training log".
        what: &'static str,
        /// The bound, in bytes.
        bound: u64,
    },
    /// Text that is not UTF-8.
    #[error("cannot read {}: not UTF-8 text", path.display())]
    NotText {
        /// The file.
        path: PathBuf,
        /// Where the text breaks.
        #[source]
        source: std::string::FromUtf8Error,
    },
}

impl ReadError {
    /// What is wrong, without the file's name: for a message that names it
    /// already (a data file's `file: why`).
    pub fn why(&self) -> String {
        match self {
            ReadError::Io { source, .. } => format!("cannot read: {source}"),
            ReadError::NotFile { kind, .. } => format!("{kind}, not a regular file"),
            ReadError::TooLarge { what, bound, .. } => format!("more than the {bound} bytes a {what} may have"),
            ReadError::NotText { source, .. } => format!("not UTF-8 text: {source}"),
        }
    }

    /// As an I/O error, for a caller whose error holds one: the operating
    /// system's own, or [`ReadError::why`].
    pub fn into_io(self) -> std::io::Error {
        match self {
            ReadError::Io { source, .. } => source,
            e => std::io::Error::other(e.why()),
        }
    }
}

/// Whether a symbolic link is followed or refused.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Links {
    /// A path the user gave: a link to a regular file is that file.
    Follow,
    /// A file of this program's inside a folder it wrote: a link there is
    /// no file it wrote, and may point anywhere.
    Refuse,
}

/// The bytes of the regular file `path` (a symbolic link followed), at most
/// `bound` of them; `what` names its kind in the error.
pub fn read(path: &Path, bound: u64, what: &'static str) -> Result<Vec<u8>, ReadError> {
    read_with(path, bound, what, Links::Follow, Past::Refuse)
}

/// [`read`] as UTF-8 text.
pub fn read_text(path: &Path, bound: u64, what: &'static str) -> Result<String, ReadError> {
    text(path, read(path, bound, what)?)
}

/// The first bytes of the regular file `path`, at most `n` of them: enough
/// to tell what a file is (a header) without reading all of it.
pub fn read_head(path: &Path, n: u64) -> Result<Vec<u8>, ReadError> {
    read_with(path, n, "file", Links::Follow, Past::Cut)
}

/// Whether `a` and `b` name one existing file: the same device and inode,
/// whether through a link, a hard link or another spelling of the path.
pub fn same_file(a: &Path, b: &Path) -> bool {
    #[cfg(unix)]
    let same = matches!((std::fs::metadata(a), std::fs::metadata(b)), (Ok(a), Ok(b)) if same_inode(&a, &b));
    #[cfg(not(unix))]
    let same = matches!((a.canonicalize(), b.canonicalize()), (Ok(a), Ok(b)) if a == b);
    same
}

/// [`read`] of a file this program wrote into one of its folders: a
/// symbolic link is refused.
pub fn read_own(path: &Path, bound: u64, what: &'static str) -> Result<Vec<u8>, ReadError> {
    read_with(path, bound, what, Links::Refuse, Past::Refuse)
}

/// [`read`]'s checks, and the file opened for a caller that streams it (to
/// hash it): at most `bound` + 1 bytes can be read from it, so more than
/// `bound` read means it is larger than its kind may be.
pub fn open(path: &Path, bound: u64, what: &'static str) -> Result<std::io::Take<std::fs::File>, ReadError> {
    open_with(path, bound, what, Links::Follow, Past::Refuse).map(|(f, _)| f)
}

/// [`read_own`]'s checks, and the file opened for a caller that streams it
/// (a large file, to copy): at most `bound` + 1 bytes can be read from it,
/// so more than `bound` read means it is larger than its kind may be.
pub fn open_own(path: &Path, bound: u64, what: &'static str) -> Result<std::io::Take<std::fs::File>, ReadError> {
    open_with(path, bound, what, Links::Refuse, Past::Refuse).map(|(f, _)| f)
}

/// The last `n` bytes (at most) of the file `path` this program, or a job
/// it started, wrote into one of its folders: a symbolic link is refused,
/// and a file of any size costs at most `n` bytes.
pub fn read_own_tail(path: &Path, n: u64) -> Result<Vec<u8>, ReadError> {
    use std::io::{Seek, SeekFrom};
    let io = |source| ReadError::Io { path: path.to_path_buf(), source };
    let (file, len) = open_with(path, u64::MAX, "log", Links::Refuse, Past::Cut)?;
    let mut file = file.into_inner();
    file.seek(SeekFrom::Start(len.saturating_sub(n))).map_err(io)?;
    let mut bytes = Vec::with_capacity(len.min(n) as usize);
    file.take(n).read_to_end(&mut bytes).map_err(io)?;
    Ok(bytes)
}

/// [`read_own`] as UTF-8 text.
pub fn read_own_text(path: &Path, bound: u64, what: &'static str) -> Result<String, ReadError> {
    text(path, read_own(path, bound, what)?)
}

fn text(path: &Path, bytes: Vec<u8>) -> Result<String, ReadError> {
    String::from_utf8(bytes).map_err(|source| ReadError::NotText { path: path.to_path_buf(), source })
}

/// What a file longer than the bound gives.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Past {
    /// An error: the file is read whole or not at all.
    Refuse,
    /// Its first bytes, up to the bound.
    Cut,
}

fn read_with(path: &Path, bound: u64, what: &'static str, links: Links, past: Past) -> Result<Vec<u8>, ReadError> {
    let (mut file, len) = open_with(path, bound, what, links, past)?;
    let mut bytes = Vec::with_capacity(len.min(bound) as usize);
    file.read_to_end(&mut bytes).map_err(|source| ReadError::Io { path: path.to_path_buf(), source })?;
    if bytes.len() as u64 > bound {
        return Err(ReadError::TooLarge { path: path.to_path_buf(), what, bound });
    }
    Ok(bytes)
}

/// The checked regular file `path`, opened to read at most `bound` bytes
/// (`bound` + 1 with [`Past::Refuse`], to see a file past it), and its size.
fn open_with(
    path: &Path,
    bound: u64,
    what: &'static str,
    links: Links,
    past: Past,
) -> Result<(std::io::Take<std::fs::File>, u64), ReadError> {
    let io = |source| ReadError::Io { path: path.to_path_buf(), source };
    let too_large = || ReadError::TooLarge { path: path.to_path_buf(), what, bound };
    let before = match links {
        Links::Follow => std::fs::metadata(path),
        Links::Refuse => std::fs::symlink_metadata(path),
    }
    .map_err(io)?;
    regular(path, &before)?;
    if before.len() > bound && past == Past::Refuse {
        return Err(too_large());
    }
    let file = std::fs::File::open(path).map_err(io)?;
    let after = file.metadata().map_err(io)?;
    regular(path, &after)?;
    if !same_inode(&before, &after) {
        return Err(io(std::io::Error::other("the file was replaced while it was opened")));
    }
    let most = if past == Past::Cut { bound } else { bound.saturating_add(1) };
    Ok((file.take(most), after.len()))
}

/// Ok for a regular file; otherwise what it is.
fn regular(path: &Path, m: &std::fs::Metadata) -> Result<(), ReadError> {
    let t = m.file_type();
    if t.is_file() {
        return Ok(());
    }
    Err(ReadError::NotFile { path: path.to_path_buf(), kind: kind(&t) })
}

/// A file type in words, for errors.
fn kind(t: &std::fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a FIFO";
        }
        if t.is_char_device() {
            return "a character device";
        }
        if t.is_block_device() {
            return "a block device";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    if t.is_dir() {
        "a folder"
    } else if t.is_symlink() {
        "a symbolic link"
    } else {
        "no regular file"
    }
}

#[cfg(unix)]
fn same_inode(a: &std::fs::Metadata, b: &std::fs::Metadata) -> bool {
    use std::os::unix::fs::MetadataExt;
    (a.dev(), a.ino()) == (b.dev(), b.ino())
}

#[cfg(not(unix))]
fn same_inode(_: &std::fs::Metadata, _: &std::fs::Metadata) -> bool {
    true
}

#[cfg(all(test, unix))]
mod tests {
    use super::*;
    use std::process::Command;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("agmr-fsio-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_regular_file_within_its_bound_is_read() {
        let d = dir("ok");
        let p = d.join("a.txt");
        std::fs::write(&p, "abc").unwrap();
        assert_eq!(read_text(&p, 3, "test file").unwrap(), "abc");
        assert_eq!(read_own(&p, 3, "test file").unwrap(), b"abc");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_file_past_its_bound_is_refused_naming_file_and_bound() {
        let d = dir("large");
        let p = d.join("a.txt");
        std::fs::write(&p, "abcd").unwrap();
        let e = read(&p, 3, "test file").unwrap_err().to_string();
        assert!(e.contains("a.txt") && e.contains("the 3 bytes a test file may have"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn devices_folders_and_fifos_are_refused_without_blocking() {
        let e = read(Path::new("/dev/zero"), 1 << 20, "test file").unwrap_err();
        assert!(matches!(e, ReadError::NotFile { kind: "a character device", .. }), "{e}");
        let d = dir("fifo");
        assert!(matches!(read(&d, 10, "test file"), Err(ReadError::NotFile { kind: "a folder", .. })));
        let fifo = d.join("fifo");
        assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
        // Opening it would block until a writer came: this returns at once.
        let e = read(&fifo, 10, "test file").unwrap_err().to_string();
        assert!(e.contains("fifo") && e.contains("a FIFO, not a regular file"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_head_is_cut_and_one_file_is_one_under_any_name() {
        let d = dir("head");
        let (p, l) = (d.join("a.txt"), d.join("l.txt"));
        std::fs::write(&p, "abcd").unwrap();
        assert_eq!(read_head(&p, 2).unwrap(), b"ab");
        assert!(matches!(read_head(Path::new("/dev/zero"), 2), Err(ReadError::NotFile { .. })));
        std::os::unix::fs::symlink(&p, &l).unwrap();
        assert!(same_file(&p, &l) && same_file(&p, &d.join(".").join("a.txt")));
        std::fs::write(d.join("b.txt"), "abcd").unwrap();
        assert!(!same_file(&p, &d.join("b.txt")) && !same_file(&p, &d.join("missing")));
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_tail_is_the_end_of_a_file_of_any_size() {
        let d = dir("tail");
        let p = d.join("a.log");
        std::fs::write(&p, "abcdef").unwrap();
        assert_eq!(read_own_tail(&p, 2).unwrap(), b"ef");
        assert_eq!(read_own_tail(&p, 100).unwrap(), b"abcdef");
        std::fs::File::options().write(true).open(&p).unwrap().set_len(16 << 30).unwrap();
        assert_eq!(read_own_tail(&p, 3).unwrap(), [0, 0, 0]);
        assert!(matches!(read_own_tail(Path::new("/dev/zero"), 3), Err(ReadError::NotFile { .. })));
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_link_is_followed_for_a_path_given_and_refused_for_an_own_file() {
        let d = dir("link");
        let (p, l) = (d.join("a.txt"), d.join("l.txt"));
        std::fs::write(&p, "abc").unwrap();
        std::os::unix::fs::symlink(&p, &l).unwrap();
        assert_eq!(read(&l, 3, "test file").unwrap(), b"abc");
        assert!(matches!(read_own(&l, 3, "test file"), Err(ReadError::NotFile { kind: "a symbolic link", .. })));
        std::os::unix::fs::symlink("/dev/zero", d.join("z")).unwrap();
        assert!(matches!(read(&d.join("z"), 3, "test file"), Err(ReadError::NotFile { kind: "a character device", .. })));
        let _ = std::fs::remove_dir_all(&d);
    }
}
