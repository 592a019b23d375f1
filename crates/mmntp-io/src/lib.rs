//! How mmntp writes and reads files, in one place for every crate (data, nn, metrics, cli).
//!
//! - [`OutputFile`] / [`write_file`]: a single output file. A regular file (or a new name) is
//!   written to a short-named temporary file in the same directory and renamed over the
//!   target; a device or FIFO (`/dev/null`, `/dev/stdout`, a named pipe) is written through,
//!   never replaced; `-` is standard output. A symbolic link is never replaced nor followed to
//!   a regular file, a directory is never replaced, and a file registered with [`protect`]
//!   (one of the running command's inputs) is never written.
//! - [`OutputDir`]: a directory that is one unit (a dataset). It is written into a fresh
//!   temporary directory beside the target and swapped into place in one rename, so readers
//!   see the old directory or the new one, never a mix.
//! - [`RunLock`]: an exclusive lock on a directory (a lock file holding the pid, taken with
//!   `flock`, so a lock left by a killed process is released by the kernel).
//! - [`regular_input`]: the size of an input that must be a regular file, checked before
//!   anything is allocated for it, and [`read_input`] / [`read_limited`] for bounded reads.
//!
//! Errors are `std::io::Error`s whose message says what was refused; the crates wrap them in
//! their own error types with the path.

use std::fs::{self, File, Metadata, OpenOptions};
use std::io::{self, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

#[cfg(unix)]
use std::os::unix::fs::MetadataExt;

/// Prefix of every temporary file or directory the project creates; with tempfile's six
/// random characters and the suffix the name is 17 bytes, so a 255-byte output name fits.
pub const TEMP_PREFIX: &str = ".mmntp-";
const TEMP_SUFFIX: &str = ".tmp";

/// A file's identity: device and inode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct FileId {
    dev: u64,
    ino: u64,
}

impl FileId {
    /// The identity of the file `path` names (following symbolic links), if it exists.
    pub fn of(path: &Path) -> Option<FileId> {
        fs::metadata(path).ok().map(|m| FileId::from_metadata(&m))
    }

    #[cfg(unix)]
    fn from_metadata(m: &Metadata) -> FileId {
        FileId {
            dev: m.dev(),
            ino: m.ino(),
        }
    }

    #[cfg(not(unix))]
    fn from_metadata(_: &Metadata) -> FileId {
        FileId { dev: 0, ino: 0 }
    }
}

/// The files this process must never write: the inputs of the running command.
static PROTECTED: Mutex<Vec<(FileId, PathBuf)>> = Mutex::new(Vec::new());

/// Registers `path` (a file, or every file directly inside a directory) as an input of the
/// running command: no output of this process may replace or write it. Paths that do not
/// exist are ignored.
pub fn protect(path: &Path) {
    let mut protected = PROTECTED.lock().unwrap_or_else(|e| e.into_inner());
    let Ok(meta) = fs::metadata(path) else {
        return;
    };
    if meta.is_dir() {
        if let Ok(entries) = fs::read_dir(path) {
            for entry in entries.flatten() {
                let p = entry.path();
                if let Ok(m) = fs::metadata(&p) {
                    if m.is_file() {
                        protected.push((FileId::from_metadata(&m), p));
                    }
                }
            }
        }
    }
    protected.push((FileId::from_metadata(&meta), path.to_owned()));
}

/// The input `path` would destroy, if it is one.
fn protected_as(path: &Path) -> Option<PathBuf> {
    let id = FileId::of(path)?;
    let protected = PROTECTED.lock().unwrap_or_else(|e| e.into_inner());
    protected
        .iter()
        .find(|(p, _)| *p == id)
        .map(|(_, input)| input.clone())
}

fn refused(message: String) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidInput, message)
}

fn is_special(meta: &Metadata) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        let t = meta.file_type();
        t.is_char_device() || t.is_block_device() || t.is_fifo() || t.is_socket()
    }
    #[cfg(not(unix))]
    {
        !meta.is_file() && !meta.is_dir()
    }
}

/// Where an output goes.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Target {
    /// `-`: standard output.
    Stdout,
    /// A device, FIFO or socket (possibly through a symbolic link): written through.
    Through,
    /// A regular file or a new name: a temporary file renamed over it.
    Replace,
}

/// Decides how `path` is written, or why it must not be.
fn target(path: &Path) -> io::Result<Target> {
    if path.as_os_str() == "-" {
        return Ok(Target::Stdout);
    }
    if let Some(input) = protected_as(path) {
        return Err(refused(format!(
            "is an input of this command ({}); refusing to overwrite it",
            input.display()
        )));
    }
    let link = match fs::symlink_metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Target::Replace),
        Err(e) => return Err(e),
    };
    if link.file_type().is_symlink() {
        return match fs::metadata(path) {
            Ok(m) if is_special(&m) => Ok(Target::Through),
            _ => Err(refused(
                "is a symbolic link; outputs never replace one or follow it to a file \
                 (give the link's target instead)"
                    .to_owned(),
            )),
        };
    }
    if link.is_dir() {
        return Err(refused("is a directory".to_owned()));
    }
    if is_special(&link) {
        return Ok(Target::Through);
    }
    Ok(Target::Replace)
}

/// Whether an output at `path` is a stream that takes one file's bytes and is written through,
/// never replaced: `-` (standard output), or a device, FIFO or socket (also through a
/// symbolic link). Commands that could write one file or a directory of them use it to know
/// that `path` is one file.
pub fn is_stream(path: &Path) -> bool {
    path.as_os_str() == "-" || fs::metadata(path).is_ok_and(|m| is_special(&m))
}

/// Creates the output directory `path` (and its parents) unless it is one already; a path that
/// exists as anything else (a file, a device such as `/dev/null`, a FIFO) is refused, never
/// touched.
pub fn create_dir(path: &Path) -> io::Result<()> {
    match fs::metadata(path) {
        Ok(m) if m.is_dir() => Ok(()),
        Ok(_) => Err(refused(
            "is not a directory, and this output is a directory of files".to_owned(),
        )),
        Err(_) => fs::create_dir_all(path),
    }
}

/// The directory a new file `path` goes in.
fn parent_of(path: &Path) -> &Path {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// A temporary file in `dir` with a short name, created with the permissions `File::create`
/// would give (0666 less the umask) rather than tempfile's private 0600, so the renamed file
/// is readable like any other output.
pub fn temp_file_in(dir: &Path) -> io::Result<tempfile::NamedTempFile> {
    let mut builder = tempfile::Builder::new();
    builder.prefix(TEMP_PREFIX).suffix(TEMP_SUFFIX);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(fs::Permissions::from_mode(0o666));
    }
    builder.tempfile_in(dir)
}

/// Writes `bytes` to `path` as the module documentation says: atomically for a regular
/// file, through a device or FIFO, to stdout for `-`; never over a symbolic link, a
/// directory or one of the command's inputs.
pub fn write_file(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let mut out = OutputFile::create(path)?;
    out.write_all(bytes)?;
    out.commit()
}

/// One output file being written; nothing is visible at the target until [`commit`]
/// (for a regular file), and a dropped, uncommitted output leaves the target untouched.
///
/// It is `Write + Seek`: for a device, FIFO or stdout the bytes are spooled to an anonymous
/// temporary file and copied through on commit, so writers that seek back (headers, zip)
/// work everywhere.
///
/// [`commit`]: OutputFile::commit
#[derive(Debug)]
pub struct OutputFile {
    path: PathBuf,
    inner: Inner,
}

#[derive(Debug)]
enum Inner {
    Replace(tempfile::NamedTempFile),
    Spool { file: File, stdout: bool },
}

impl OutputFile {
    /// Starts writing `path` (see [`write_file`] for the rules).
    pub fn create(path: &Path) -> io::Result<OutputFile> {
        let inner = match target(path)? {
            Target::Replace => Inner::Replace(temp_file_in(parent_of(path))?),
            Target::Through => Inner::Spool {
                file: tempfile::tempfile()?,
                stdout: false,
            },
            Target::Stdout => Inner::Spool {
                file: tempfile::tempfile()?,
                stdout: true,
            },
        };
        Ok(OutputFile {
            path: path.to_owned(),
            inner,
        })
    }

    /// The file being written (the temporary file or the spool).
    pub fn file(&mut self) -> &mut File {
        match &mut self.inner {
            Inner::Replace(temp) => temp.as_file_mut(),
            Inner::Spool { file, .. } => file,
        }
    }

    /// Makes the output visible: syncs and renames the temporary file over the target
    /// (checked again, so a link or input that appeared meanwhile is not replaced), or copies
    /// the spool through the device, FIFO or stdout.
    pub fn commit(self) -> io::Result<()> {
        match self.inner {
            Inner::Replace(temp) => {
                temp.as_file().sync_all()?;
                match target(&self.path)? {
                    Target::Replace => {
                        temp.persist(&self.path).map_err(|e| e.error)?;
                    }
                    _ => return Err(refused("changed while it was written".to_owned())),
                }
                Ok(())
            }
            Inner::Spool { mut file, stdout } => {
                file.seek(SeekFrom::Start(0))?;
                if stdout {
                    let mut out = io::stdout().lock();
                    io::copy(&mut file, &mut out)?;
                    out.flush()
                } else {
                    let mut out = OpenOptions::new().write(true).open(&self.path)?;
                    io::copy(&mut file, &mut out)?;
                    out.flush()
                }
            }
        }
    }
}

impl Write for OutputFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.file().write(buf)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.file().flush()
    }
}

impl Seek for OutputFile {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        self.file().seek(pos)
    }
}

/// A directory written as one unit: files go into [`OutputDir::path`], a fresh temporary
/// directory beside the target, and [`OutputDir::commit`] swaps it into place with one
/// rename (Linux `renameat2(RENAME_EXCHANGE)` when the target exists), then deletes the old
/// contents. A process killed at any point leaves the old directory or the new one, plus at
/// most a `.mmntp-*.tmp` directory beside it. Dropped uncommitted, the temporary directory
/// is deleted.
#[derive(Debug)]
pub struct OutputDir {
    target: PathBuf,
    temp: Option<tempfile::TempDir>,
}

impl OutputDir {
    /// Starts a new version of the directory `target`. An existing target must be a real
    /// directory (not a symbolic link) whose entries are all names `replaceable` accepts
    /// (the files of an earlier version), and must hold none of the command's inputs;
    /// anything else is refused, so no unrelated file is ever deleted.
    pub fn create(target: &Path, replaceable: impl Fn(&str) -> bool) -> io::Result<OutputDir> {
        match fs::symlink_metadata(target) {
            Ok(m) if m.file_type().is_symlink() => {
                return Err(refused(
                    "is a symbolic link; a directory output never replaces one".to_owned(),
                ))
            }
            Ok(m) if !m.is_dir() => {
                return Err(refused("exists and is not a directory".to_owned()))
            }
            Ok(_) => {
                for entry in fs::read_dir(target)? {
                    let entry = entry?;
                    let name = entry.file_name();
                    let name = name.to_string_lossy();
                    if !replaceable(&name) {
                        return Err(refused(format!(
                            "holds `{name}`, which this command did not write; refusing to \
                             replace the directory (choose a new or empty one)"
                        )));
                    }
                    if let Some(input) = protected_as(&entry.path()) {
                        return Err(refused(format!(
                            "holds an input of this command ({})",
                            input.display()
                        )));
                    }
                }
            }
            Err(e) if e.kind() == io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
        let parent = parent_of(target);
        fs::create_dir_all(parent)?;
        let mut builder = tempfile::Builder::new();
        builder.prefix(TEMP_PREFIX).suffix(TEMP_SUFFIX);
        #[cfg(unix)]
        {
            // tempfile makes directories private (0700); a dataset is not (0777 less the umask).
            use std::os::unix::fs::PermissionsExt;
            builder.permissions(fs::Permissions::from_mode(0o777));
        }
        let temp = builder.tempdir_in(parent)?;
        Ok(OutputDir {
            target: target.to_owned(),
            temp: Some(temp),
        })
    }

    /// The temporary directory to write the files into.
    pub fn path(&self) -> &Path {
        self.temp.as_ref().map_or(&self.target, |t| t.path())
    }

    /// The directory the files will be in once committed.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Syncs the new files and swaps the directory into place.
    pub fn commit(mut self) -> io::Result<()> {
        let Some(temp) = self.temp.take() else {
            return Ok(());
        };
        let temp = temp.keep();
        for entry in fs::read_dir(&temp)? {
            let entry = entry?;
            if entry.file_type()?.is_file() {
                File::open(entry.path())?.sync_all()?;
            }
        }
        sync_dir(&temp);
        let exists = fs::symlink_metadata(&self.target).is_ok();
        let result = if exists {
            swap_dirs(&temp, &self.target)
        } else {
            fs::rename(&temp, &self.target)
        };
        if let Err(e) = result {
            let _ = fs::remove_dir_all(&temp);
            return Err(e);
        }
        sync_dir(parent_of(&self.target));
        if exists {
            // `temp` now holds the old version.
            let _ = fs::remove_dir_all(&temp);
        }
        Ok(())
    }
}

fn sync_dir(dir: &Path) {
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
}

/// Exchanges two directories atomically where the kernel can (Linux), else moves the old
/// one aside first (a kill between the two renames then leaves the old version in the
/// temporary directory).
fn swap_dirs(new: &Path, target: &Path) -> io::Result<()> {
    #[cfg(target_os = "linux")]
    {
        use rustix::fs::{renameat_with, RenameFlags, CWD};
        match renameat_with(CWD, new, CWD, target, RenameFlags::EXCHANGE) {
            Ok(()) => return Ok(()),
            Err(e) if e == rustix::io::Errno::INVAL || e == rustix::io::Errno::NOSYS => {}
            Err(e) => return Err(e.into()),
        }
    }
    let aside = tempfile::Builder::new()
        .prefix(TEMP_PREFIX)
        .suffix(TEMP_SUFFIX)
        .tempdir_in(parent_of(target))?
        .keep();
    let aside = aside.join("old");
    fs::rename(target, &aside)?;
    fs::rename(new, target)?;
    fs::rename(aside.parent().unwrap_or(&aside), new)
}

/// An exclusive lock on a directory, held until dropped: `DIR/NAME` holds the pid of the
/// holder and is locked with `flock`, which the kernel releases when the process dies, so a
/// lock file left by a killed process is simply taken again.
#[derive(Debug)]
pub struct RunLock {
    _file: File,
}

impl RunLock {
    /// Takes the lock or says which process holds it.
    pub fn acquire(dir: &Path, name: &str) -> io::Result<RunLock> {
        let path = dir.join(name);
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)?;
        #[cfg(unix)]
        {
            use rustix::fs::{flock, FlockOperation};
            if flock(&file, FlockOperation::NonBlockingLockExclusive).is_err() {
                let mut pid = String::new();
                let _ = file.read_to_string(&mut pid);
                return Err(io::Error::new(
                    io::ErrorKind::WouldBlock,
                    format!(
                        "is in use by another mmntp process (pid {}, lock file {})",
                        pid.trim(),
                        path.display()
                    ),
                ));
            }
        }
        file.set_len(0)?;
        file.write_all(format!("{}\n", std::process::id()).as_bytes())?;
        file.flush()?;
        Ok(RunLock { _file: file })
    }
}

/// The length of `path`, which must be a regular file (a device, FIFO or directory has no
/// length to check a header against; `what` names the input in the error).
pub fn regular_input(path: &Path, what: &str) -> io::Result<u64> {
    let meta = fs::metadata(path)?;
    if !meta.is_file() {
        let kind = if meta.is_dir() {
            "a directory"
        } else {
            "not a regular file (a device, FIFO or socket)"
        };
        return Err(refused(format!("is {kind}; {what} must be a regular file")));
    }
    Ok(meta.len())
}

/// Reads all of `reader`, failing once more than `limit` bytes have come.
pub fn read_limited(mut reader: impl Read, limit: u64) -> io::Result<Vec<u8>> {
    let mut bytes = Vec::new();
    reader
        .by_ref()
        .take(limit.saturating_add(1))
        .read_to_end(&mut bytes)?;
    if bytes.len() as u64 > limit {
        return Err(refused(format!(
            "is larger than the {limit} bytes it may hold"
        )));
    }
    Ok(bytes)
}

/// Largest input read from a pipe, FIFO or device (which has no length to check).
pub const STREAM_LIMIT: u64 = 1 << 30;

/// Streams already read, by path: a non-seekable input (`<(cat file)`, a FIFO) can be read
/// only once, and some commands read an input twice.
static STREAMS: Mutex<Vec<(PathBuf, std::sync::Arc<[u8]>)>> = Mutex::new(Vec::new());

/// An input opened for reading: a regular file, or the bytes of a stream read once.
#[derive(Debug)]
pub enum Input {
    File(File),
    Memory(io::Cursor<std::sync::Arc<[u8]>>),
}

impl Read for Input {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match self {
            Input::File(f) => f.read(buf),
            Input::Memory(m) => m.read(buf),
        }
    }
}

/// Opens an input: a regular file as it is; a pipe, FIFO or device is read once, whole, into
/// memory (and given again to later opens of the same path), up to [`STREAM_LIMIT`] bytes,
/// and refused at once when its first bytes are not text (`/dev/zero`, `/dev/urandom`: every
/// recording format is text). A directory is refused. A FIFO without a writer blocks like
/// any reader of it would.
pub fn open_input(path: &Path) -> io::Result<Input> {
    let meta = fs::metadata(path)?;
    if meta.is_dir() {
        return Err(refused("is a directory".to_owned()));
    }
    if meta.is_file() {
        return Ok(Input::File(File::open(path)?));
    }
    let mut streams = STREAMS.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((_, bytes)) = streams.iter().find(|(p, _)| p == path) {
        return Ok(Input::Memory(io::Cursor::new(bytes.clone())));
    }
    let mut file = File::open(path)?;
    let mut bytes = Vec::new();
    (&mut file).take(64 << 10).read_to_end(&mut bytes)?;
    check_text(&bytes)?;
    let rest = read_limited(file, STREAM_LIMIT - bytes.len() as u64)?;
    bytes.extend_from_slice(&rest);
    let bytes: std::sync::Arc<[u8]> = bytes.into();
    streams.push((path.to_owned(), bytes.clone()));
    Ok(Input::Memory(io::Cursor::new(bytes)))
}

/// Refuses bytes that cannot be the start of a text file: a NUL byte or invalid UTF-8
/// (an incomplete character at the very end is allowed: the sample may cut one).
fn check_text(sample: &[u8]) -> io::Result<()> {
    let bad =
        sample.contains(&0) || std::str::from_utf8(sample).is_err_and(|e| e.error_len().is_some());
    if bad {
        return Err(refused(
            "is not a text file (its first bytes hold NUL or invalid UTF-8); recordings are text"
                .to_owned(),
        ));
    }
    Ok(())
}

/// Reads a whole input through [`open_input`]: a regular file up to its real length, a stream
/// once and up to [`STREAM_LIMIT`].
pub fn read_input_bytes(path: &Path) -> io::Result<Vec<u8>> {
    match open_input(path)? {
        Input::File(mut f) => {
            let len = f.metadata()?.len();
            let mut bytes = Vec::with_capacity(len as usize);
            f.read_to_end(&mut bytes)?;
            Ok(bytes)
        }
        Input::Memory(m) => Ok(m.into_inner().to_vec()),
    }
}

/// Reads a whole input once: a regular file up to its length, anything else (a pipe from
/// process substitution, a FIFO) up to `limit` bytes, so a stream is read exactly once and
/// an endless device cannot exhaust memory.
pub fn read_input(path: &Path, limit: u64) -> io::Result<Vec<u8>> {
    let file = File::open(path)?;
    let meta = file.metadata()?;
    if meta.is_dir() {
        return Err(refused("is a directory".to_owned()));
    }
    if meta.is_file() && meta.len() > limit {
        return Err(refused(format!(
            "is {} bytes, larger than the {limit} bytes it may hold",
            meta.len()
        )));
    }
    read_limited(file, limit)
}

/// The environment variable naming a directory where [`report_skip`] leaves one file per
/// skipped check; `cargo xtask test` (and so `ci`) sets it and lists the files at the end.
pub const SKIP_LOG_ENV: &str = "MMNTP_SKIP_LOG";

/// Reports, from a test, that it skipped some or all of its checks (shared data, numpy,
/// torch or a solver absent), so the skip shows up in a normal run instead of passing as `ok`.
///
/// The line `SKIP: <test binary>::<test>: <why>` goes to the process's standard error through
/// `std::io::stderr()` itself, which the test harness does not capture (it captures only the
/// `print!` family), and, when [`SKIP_LOG_ENV`] names a directory, into a new file there.
/// The test's name is the harness's name for the running thread.
pub fn report_skip(why: &str) {
    let test = std::thread::current()
        .name()
        .unwrap_or("unnamed test")
        .to_owned();
    // The test binary is `<name>-<hash>`.
    let binary = std::env::current_exe()
        .ok()
        .and_then(|p| p.file_stem().map(|s| s.to_string_lossy().into_owned()))
        .map(|s| s.rsplit_once('-').map_or(s.clone(), |(a, _)| a.to_owned()))
        .unwrap_or_default();
    let line = format!("SKIP: {binary}::{test}: {why}\n");
    let _ = io::stderr().write_all(line.as_bytes());
    if let Some(dir) = std::env::var_os(SKIP_LOG_ENV) {
        if let Err(e) = record_skip(Path::new(&dir), &line) {
            let _ = writeln!(io::stderr(), "SKIP: cannot record the skip in {dir:?}: {e}");
        }
    }
}

/// Leaves `line` in a new file `skip-*` of `dir` (one file per skip: tests run in parallel).
fn record_skip(dir: &Path, line: &str) -> io::Result<()> {
    let (mut file, _) = tempfile::Builder::new()
        .prefix("skip-")
        .tempfile_in(dir)?
        .keep()
        .map_err(|e| e.error)?;
    file.write_all(line.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_recorded_skip_is_its_own_file() {
        let dir = tempfile::tempdir().unwrap();
        record_skip(dir.path(), "SKIP: a::b: one\n").unwrap();
        record_skip(dir.path(), "SKIP: a::c: two\n").unwrap();
        let mut lines: Vec<String> = fs::read_dir(dir.path())
            .unwrap()
            .map(|e| fs::read_to_string(e.unwrap().path()).unwrap())
            .collect();
        lines.sort();
        assert_eq!(lines, ["SKIP: a::b: one\n", "SKIP: a::c: two\n"]);
        assert!(record_skip(&dir.path().join("missing"), "x").is_err());
    }

    #[test]
    fn a_regular_file_is_replaced_whole_and_a_long_name_fits() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a".repeat(250));
        write_file(&path, b"one").unwrap();
        write_file(&path, b"two").unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"two");
        let names: Vec<_> = fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1, "no temporary file is left");
    }

    #[test]
    fn a_write_into_a_missing_directory_fails_and_creates_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing").join("out.json");
        let err = write_file(&missing, b"x").unwrap_err();
        assert_eq!(err.kind(), io::ErrorKind::NotFound, "{err}");
        assert!(!dir.path().join("missing").exists());
        // A path through a regular file fails the same way, and the file is left whole.
        let file = dir.path().join("file");
        fs::write(&file, b"keep").unwrap();
        assert!(write_file(&file.join("out.json"), b"x").is_err());
        assert_eq!(fs::read(&file).unwrap(), b"keep");
        let names: Vec<_> = fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1, "no temporary file is left");
    }

    #[cfg(unix)]
    #[test]
    fn a_symlink_is_never_replaced_and_a_device_is_written_through() {
        let dir = tempfile::tempdir().unwrap();
        let real = dir.path().join("real");
        fs::write(&real, b"keep").unwrap();
        let link = dir.path().join("link");
        std::os::unix::fs::symlink(&real, &link).unwrap();
        let err = write_file(&link, b"x").unwrap_err();
        assert!(err.to_string().contains("symbolic link"), "{err}");
        assert_eq!(fs::read(&real).unwrap(), b"keep");
        assert!(fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        write_file(Path::new("/dev/null"), b"gone").unwrap();
        assert!(!fs::metadata("/dev/null").unwrap().is_file());
    }

    #[test]
    fn a_protected_input_is_never_written() {
        // Kept, so that its inode is not reused by another test's file while this process
        // runs (a command's inputs exist for the whole command).
        let dir = tempfile::tempdir().unwrap().keep();
        let input = dir.join("input.csv");
        fs::write(&input, b"data").unwrap();
        protect(&input);
        let err = write_file(&input, b"x").unwrap_err();
        assert!(err.to_string().contains("input of this command"), "{err}");
        assert_eq!(fs::read(&input).unwrap(), b"data");
    }

    #[test]
    fn a_directory_is_swapped_whole_and_foreign_files_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("ds");
        let ok = |n: &str| n.ends_with(".bin");
        let out = OutputDir::create(&target, ok).unwrap();
        fs::write(out.path().join("a.bin"), b"1").unwrap();
        out.commit().unwrap();
        let out = OutputDir::create(&target, ok).unwrap();
        fs::write(out.path().join("b.bin"), b"2").unwrap();
        out.commit().unwrap();
        let mut names: Vec<String> = fs::read_dir(&target)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(names, ["b.bin"]);
        assert_eq!(
            fs::read_dir(dir.path()).unwrap().count(),
            1,
            "no temp dir left"
        );
        fs::write(target.join("notes.txt"), b"mine").unwrap();
        let err = OutputDir::create(&target, ok).unwrap_err();
        assert!(err.to_string().contains("notes.txt"), "{err}");
    }

    #[cfg(unix)]
    #[test]
    fn a_second_lock_is_refused_and_names_the_holder() {
        let dir = tempfile::tempdir().unwrap();
        let first = RunLock::acquire(dir.path(), "lock").unwrap();
        let err = RunLock::acquire(dir.path(), "lock").unwrap_err();
        assert!(
            err.to_string().contains(&std::process::id().to_string()),
            "{err}"
        );
        drop(first);
        RunLock::acquire(dir.path(), "lock").unwrap();
    }

    #[cfg(unix)]
    #[test]
    fn endless_binary_streams_are_refused_at_once() {
        let err = open_input(Path::new("/dev/zero")).unwrap_err();
        assert!(err.to_string().contains("not a text file"), "{err}");
        let err = open_input(Path::new("/dev/urandom")).unwrap_err();
        assert!(err.to_string().contains("not a text file"), "{err}");
    }

    #[test]
    fn limited_reads_stop_at_the_limit() {
        assert_eq!(read_limited(&b"abc"[..], 3).unwrap(), b"abc");
        assert!(read_limited(io::repeat(0), 1000).is_err());
    }
}
