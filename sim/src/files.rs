//! Output files written whole or not at all. A file is written beside its final name under a
//! hidden temporary one, synced, and renamed over the final name only once complete: a full
//! disk, a failed write or a crash never leaves a partial file under the final name (nor
//! destroys the file that was there). A failed write removes its temporary; only a process
//! killed mid-write leaves one (`.NAME.PID.N.tmp`, beside `NAME`).
//!
//! A path that exists and is neither a regular file nor a directory is written in place only
//! when it is named as a device (`/dev/stdout`, `/dev/null`, `/dev/pts/0`, `/proc/self/fd/1`):
//! there is no file to rename over (and a name in /dev is written in place whatever it leads
//! to: `/dev/stdout` may be a regular file, but the name is not ours to replace). Anything else that is not a regular file (a FIFO, a device
//! reached through a link elsewhere) is refused, and so is a symlink of another user in a
//! sticky, world-writable directory (`/tmp`), whatever it points to. A file replaced keeps its
//! permissions only if it is this user's own and not writable by others.
//!
//! Inputs are read through [`read_limited`] (or opened through [`open_regular`]): a regular
//! file only, never more than a limit, so that a FIFO, `/dev/zero` or a huge file fails fast,
//! naming the file.

use std::ffi::OsString;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Read, Write};
use std::os::unix::fs::{FileTypeExt, MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::{Context, Result, bail};

/// Writes the file `path` with `write`, all or nothing (see the module's doc). An error from
/// `write` is returned with the path, and nothing is left under `path` or beside it.
pub fn write_atomic<T>(path: &Path, write: impl FnOnce(&mut AtomicFile) -> Result<T>) -> Result<T> {
    write_atomic_mode(path, None, write)
}

/// [`write_atomic`], the file given permissions `mode` if some (from its creation on: a private
/// key is never readable by others, not even empty), else as [`AtomicFile::create`] gives them.
pub fn write_atomic_mode<T>(
    path: &Path,
    mode: Option<u32>,
    write: impl FnOnce(&mut AtomicFile) -> Result<T>,
) -> Result<T> {
    let mut file = AtomicFile::create_mode(path, mode)?;
    let value = write(&mut file).with_context(|| format!("writing {}", path.display()))?;
    file.commit()?;
    Ok(value)
}

/// A file being written: [`Write`] into it, then [`AtomicFile::commit`]. Dropped without a
/// commit (an error, a panic) it removes its temporary, so that nothing of it is left.
#[derive(Debug)]
pub struct AtomicFile {
    path: PathBuf,
    /// The temporary beside `path`, `None` once renamed or when `path` is written in place.
    temp: Option<PathBuf>,
    out: BufWriter<File>,
}

/// Makes temporary names unique within a process (the process id makes them unique between).
static SEQUENCE: AtomicU64 = AtomicU64::new(0);

impl AtomicFile {
    /// Starts writing `path`: creates a new temporary beside it (in the same directory, so that
    /// the rename cannot cross file systems), with the permissions of the file it will replace,
    /// if that is this user's own and not writable by others.
    pub fn create(path: &Path) -> Result<AtomicFile> {
        Self::create_mode(path, None)
    }

    /// [`AtomicFile::create`], with permissions `mode` instead if some.
    fn create_mode(path: &Path, mode: Option<u32>) -> Result<AtomicFile> {
        refuse_foreign_link(path)?;
        let existing = std::fs::metadata(path).ok();
        if let Some(m) = &existing {
            if m.is_dir() {
                bail!("cannot write {}: it is a directory", path.display());
            }
            // A name in /dev is written in place even when it leads to a regular file
            // (`--trace /dev/stdout > out.csv`): renaming over it would replace the name in
            // /dev, not write the file.
            if named_device(path) || !m.is_file() {
                if !named_device(path) {
                    bail!(
                        "cannot write {}: it is {}, not a regular file (a device is written into only \
                         when named by its path in /dev)",
                        path.display(),
                        kind(&m.file_type())
                    );
                }
                return Ok(AtomicFile {
                    path: path.into(),
                    temp: None,
                    out: BufWriter::new(open_device(path)?),
                });
            }
        }
        let Some(name) = path.file_name() else {
            bail!("cannot write {}: not a file name", path.display());
        };
        let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
        let (temp, file) = loop {
            let mut temp_name = OsString::from(".");
            temp_name.push(name);
            temp_name.push(format!(
                ".{}.{}.tmp",
                std::process::id(),
                SEQUENCE.fetch_add(1, Ordering::Relaxed)
            ));
            let temp = dir.join(temp_name);
            // create_new: never an existing file (a stale temporary of an earlier process with
            // this id, or a symlink planted there).
            match OpenOptions::new().write(true).create_new(true).mode(mode.unwrap_or(0o666)).open(&temp) {
                Ok(file) => break (temp, file),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(e) => {
                    return Err(e).with_context(|| {
                        format!("cannot create {} (beside {})", temp.display(), path.display())
                    });
                }
            }
        };
        let file = AtomicFile { path: path.into(), temp: Some(temp), out: BufWriter::new(file) };
        if let Some(mode) = mode {
            file.out
                .get_ref()
                .set_permissions(std::fs::Permissions::from_mode(mode))
                .with_context(|| format!("cannot give {} its permissions", path.display()))?;
        } else if let Some(m) = existing.filter(|m| m.uid() == euid() && m.mode() & 0o002 == 0) {
            file.out.get_ref().set_permissions(m.permissions()).with_context(|| {
                format!("cannot give the permissions of {} to its replacement", path.display())
            })?;
        }
        Ok(file)
    }

    /// Flushes and syncs the file and renames it over the final name (then syncs the
    /// directory, so that the rename is durable too). On an error nothing is left.
    pub fn commit(mut self) -> Result<()> {
        let path = self.path.clone();
        self.out.flush().with_context(|| format!("writing {}", path.display()))?;
        let Some(temp) = self.temp.clone() else {
            return Ok(());
        };
        self.out.get_ref().sync_all().with_context(|| format!("writing {}", path.display()))?;
        std::fs::rename(&temp, &path)
            .with_context(|| format!("cannot rename {} to {}", temp.display(), path.display()))?;
        self.temp = None;
        let dir = temp.parent().unwrap_or(Path::new("."));
        File::open(dir).and_then(|d| d.sync_all()).with_context(|| {
            format!("wrote {}, but cannot sync its directory {}", path.display(), dir.display())
        })
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.out.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if let Some(temp) = self.temp.take() {
            // Nothing to report it to: the write has already failed, with its own error.
            let _ = std::fs::remove_file(temp);
        }
    }
}

/// This process's effective user id.
fn euid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// What a file that is not a regular one is, for an error.
fn kind(t: &std::fs::FileType) -> &'static str {
    if t.is_fifo() {
        "a FIFO"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_socket() {
        "a socket"
    } else if t.is_dir() {
        "a directory"
    } else {
        "not a regular file"
    }
}

/// Whether `path` names a device as one: a name in `/dev` (not in `/dev/shm` or `/dev/mqueue`,
/// which anyone may write), `/dev/fd`, `/dev/pts` or `/proc/self/fd`.
fn named_device(path: &Path) -> bool {
    let parent = path.parent().and_then(Path::to_str);
    matches!(parent, Some("/dev" | "/dev/fd" | "/dev/pts" | "/proc/self/fd"))
}

/// Opens the device `path` for writing without blocking in `open` (a FIFO without a reader
/// fails at once instead of hanging), then makes its writes blocking again.
fn open_device(path: &Path) -> Result<File> {
    use std::os::fd::AsRawFd;
    let file = OpenOptions::new()
        .write(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)
        .with_context(|| format!("cannot open {}", path.display()))?;
    let fd = file.as_raw_fd();
    // SAFETY: fd is the open descriptor `file` owns; F_GETFL and F_SETFL take an int and touch
    // no memory.
    let cleared = unsafe {
        let flags = libc::fcntl(fd, libc::F_GETFL);
        flags >= 0 && libc::fcntl(fd, libc::F_SETFL, flags & !libc::O_NONBLOCK) == 0
    };
    if !cleared {
        return Err(std::io::Error::last_os_error())
            .with_context(|| format!("cannot open {}", path.display()));
    }
    Ok(file)
}

/// Refuses `path` if it is a symlink that another user owns in a sticky, world-writable
/// directory (such as `/tmp`), as the kernel's `fs.protected_symlinks` would: whoever planted
/// it chooses what a write through it reaches. The directory's owner's links are followed.
fn refuse_foreign_link(path: &Path) -> Result<()> {
    let Ok(link) = std::fs::symlink_metadata(path) else { return Ok(()) };
    if !link.file_type().is_symlink() || link.uid() == euid() {
        return Ok(());
    }
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let d = std::fs::metadata(dir).with_context(|| format!("cannot examine {}", dir.display()))?;
    if d.mode() & 0o1002 == 0o1002 && link.uid() != d.uid() {
        bail!(
            "cannot write {}: it is a symlink of another user (uid {}) in the sticky, world-writable \
             directory {}; refusing to follow it",
            path.display(),
            link.uid(),
            dir.display()
        );
    }
    Ok(())
}

/// Creates (or truncates) the file `path` to be written in place as a run goes (a node's row
/// stream or log), under the rules of [`AtomicFile::create`] but for the rename: no symlink of
/// another user in a sticky directory, nothing but a regular file (a FIFO or a device is refused,
/// never waited on or written into).
pub fn create_in_place(path: &Path) -> Result<File> {
    refuse_foreign_link(path)?;
    if let Ok(m) = std::fs::metadata(path)
        && !m.is_file()
    {
        bail!("cannot write {}: it is {}, not a regular file", path.display(), kind(&m.file_type()));
    }
    // Without blocking in `open`, and checked again once open: a FIFO swapped in meanwhile is
    // refused too.
    let file = OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)
        .with_context(|| format!("cannot create {}", path.display()))?;
    let m = file.metadata().with_context(|| format!("cannot create {}", path.display()))?;
    if !m.is_file() {
        bail!("cannot write {}: it is {}, not a regular file", path.display(), kind(&m.file_type()));
    }
    Ok(file)
}

/// Opens `path` for reading if it is a regular file (without blocking in `open`: a FIFO is
/// refused, not waited on); anything else is an error naming it.
pub fn open_regular(path: &Path) -> std::result::Result<File, String> {
    let file = OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let m = file.metadata().map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    if !m.is_file() {
        return Err(format!(
            "cannot read {}: it is {}, not a regular file",
            path.display(),
            kind(&m.file_type())
        ));
    }
    Ok(file)
}

/// The `kB` figures named by `fields` (`VmHWM:`, `MemAvailable:`, ...) in one read of a `/proc`
/// table such as `/proc/self/status` or `/proc/meminfo`: `None` for one it does not give.
pub fn proc_kb<const N: usize>(path: &str, fields: [&str; N]) -> [Option<u64>; N] {
    let text = read_limited(Path::new(path), 64 << 10).unwrap_or_default();
    let text = String::from_utf8_lossy(&text);
    fields.map(|field| {
        let value = text.lines().find_map(|l| l.strip_prefix(field))?;
        value.trim().trim_end_matches("kB").trim().parse().ok()
    })
}

/// The bytes of the regular file `path`, at most `limit` of them: a larger file, or anything
/// but a regular file, is an error naming it, found before anything is allocated for it.
pub fn read_limited(path: &Path, limit: u64) -> std::result::Result<Vec<u8>, String> {
    let too_big = |len: u64| {
        format!(
            "cannot read {}: {len} bytes or more, over the limit of {limit} bytes for this file",
            path.display()
        )
    };
    let file = open_regular(path)?;
    let len = file.metadata().map_err(|e| format!("cannot read {}: {e}", path.display()))?.len();
    if len > limit {
        return Err(too_big(len));
    }
    let mut bytes = Vec::with_capacity(len as usize);
    file.take(limit + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    if bytes.len() as u64 > limit {
        return Err(too_big(bytes.len() as u64));
    }
    Ok(bytes)
}

/// Makes the output directory `dir`, and its parents, if it is missing. Something in the way
/// that is not a directory is an error that names it.
pub fn output_dir(dir: &Path) -> std::result::Result<(), String> {
    match std::fs::metadata(dir) {
        Ok(m) if m.is_dir() => Ok(()),
        Ok(_) => {
            Err(format!("{} is not a directory: it is in the way of the output directory", dir.display()))
        }
        Err(_) => std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot make the output directory {}: {e}", dir.display())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_proc_table_gives_its_figures_in_one_read_and_none_for_one_it_lacks() {
        let [peak, resident, none] = proc_kb("/proc/self/status", ["VmHWM:", "VmRSS:", "NoSuchField:"]);
        let (peak, resident) = (peak.expect("VmHWM"), resident.expect("VmRSS"));
        assert!(peak >= resident && resident > 0, "VmHWM {peak} kB, VmRSS {resident} kB");
        assert_eq!(none, None);
        assert_eq!(proc_kb("/proc/no-such-table", ["MemAvailable:"]), [None]);
    }

    /// A fresh, empty directory for one test.
    fn scratch(test: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("etcnet-files-{}-{test}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn listing(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn success_leaves_exactly_the_final_file() {
        let dir = scratch("success");
        let path = dir.join("out.csv");
        let n = write_atomic(&path, |w| {
            w.write_all(b"a,b\n1,2\n")?;
            Ok(7)
        })
        .unwrap();
        assert_eq!(n, 7);
        assert_eq!(std::fs::read(&path).unwrap(), b"a,b\n1,2\n");
        assert_eq!(listing(&dir), ["out.csv"]);
        // Again over it: replaced whole.
        write_atomic(&path, |w| Ok(w.write_all(b"new\n")?)).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new\n");
        assert_eq!(listing(&dir), ["out.csv"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_failure_midway_leaves_nothing_and_keeps_the_old_file() {
        let dir = scratch("midway");
        let path = dir.join("out.json");
        // More than the buffer holds, so that part of it has reached the temporary.
        let err = write_atomic(&path, |w| -> Result<()> {
            w.write_all(&vec![b'x'; 100_000])?;
            bail!("the disk is full");
        })
        .unwrap_err();
        assert!(
            format!("{err:#}").contains("out.json") && format!("{err:#}").contains("the disk is full"),
            "{err:#}"
        );
        assert_eq!(listing(&dir), Vec::<String>::new());
        std::fs::write(&path, "old\n").unwrap();
        assert!(
            write_atomic(&path, |w| -> Result<()> {
                w.write_all(b"partial")?;
                bail!("the disk is full")
            })
            .is_err()
        );
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "old\n");
        assert_eq!(listing(&dir), ["out.json"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_panic_midway_leaves_nothing() {
        let dir = scratch("panic");
        let path = dir.join("out.csv");
        let result = std::panic::catch_unwind(|| {
            let _ = write_atomic(&path, |w| -> Result<()> {
                w.write_all(&vec![b'x'; 100_000])?;
                panic!("mid-write");
            });
        });
        assert!(result.is_err());
        assert_eq!(listing(&dir), Vec::<String>::new());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_missing_directory_or_a_directory_as_target_is_an_error_naming_the_path() {
        let dir = scratch("missing");
        let path = dir.join("no").join("such").join("out.csv");
        let err = write_atomic(&path, |w| Ok(w.write_all(b"x")?)).unwrap_err();
        assert!(format!("{err:#}").contains(&path.display().to_string()), "{err:#}");
        let err = write_atomic(&dir, |w| Ok(w.write_all(b"x")?)).unwrap_err();
        assert!(format!("{err:#}").contains("is a directory"), "{err:#}");
        assert_eq!(listing(&dir), Vec::<String>::new());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_device_is_written_in_place_and_its_failure_reported() {
        // /dev/full is a character device whose writes fail with ENOSPC: nothing to rename over,
        // so it is written in place, and the full disk comes back as an error naming it.
        let full = Path::new("/dev/full");
        let err = write_atomic(full, |w| Ok(w.write_all(&vec![b'x'; 100_000])?)).unwrap_err();
        let text = format!("{err:#}");
        assert!(text.contains("/dev/full") && text.contains("No space left"), "{text}");
        assert!(!std::fs::metadata(full).unwrap().is_file(), "/dev/full is still the device");
        write_atomic(Path::new("/dev/null"), |w| Ok(w.write_all(b"x")?)).unwrap();
        assert!(!std::fs::metadata("/dev/null").unwrap().is_file());
    }

    #[test]
    fn the_replacement_keeps_the_old_file_s_permissions() {
        let dir = scratch("mode");
        let path = dir.join("private.json");
        std::fs::write(&path, "old").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        write_atomic(&path, |w| Ok(w.write_all(b"new")?)).unwrap();
        assert_eq!(std::fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o600);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_file_of_others_writable_by_all_is_replaced_with_this_user_s_permissions() {
        let dir = scratch("mode666");
        let path = dir.join("shared.csv");
        std::fs::write(&path, "old").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o666)).unwrap();
        write_atomic(&path, |w| Ok(w.write_all(b"new")?)).unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode & 0o022, 0, "0{mode:o}: still writable by others");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_device_reached_through_a_link_elsewhere_is_refused() {
        let dir = scratch("devlink");
        let link = dir.join("x.csv");
        std::os::unix::fs::symlink("/dev/null", &link).unwrap();
        let err = write_atomic(&link, |w| Ok(w.write_all(b"x")?)).unwrap_err();
        let text = format!("{err:#}");
        assert!(text.contains("x.csv") && text.contains("character device"), "{text}");
        assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink(), "the link stays");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn read_limited_takes_regular_files_within_the_limit_only() {
        let dir = scratch("read");
        let path = dir.join("in.rec");
        std::fs::write(&path, b"12345").unwrap();
        assert_eq!(read_limited(&path, 5).unwrap(), b"12345");
        let err = read_limited(&path, 4).unwrap_err();
        assert!(err.contains("in.rec") && err.contains("limit of 4 bytes"), "{err}");
        let err = read_limited(Path::new("/dev/zero"), 1 << 20).unwrap_err();
        assert!(err.contains("/dev/zero") && err.contains("character device"), "{err}");
        let err = read_limited(&dir, 1 << 20).unwrap_err();
        assert!(err.contains("directory"), "{err}");
        let err = read_limited(&dir.join("missing"), 1).unwrap_err();
        assert!(err.contains("missing"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_named_descriptor_of_a_regular_file_is_written_in_place() {
        use std::os::fd::AsRawFd;
        let dir = scratch("fd");
        let path = dir.join("stdout.csv");
        let file = File::create(&path).unwrap();
        let named = PathBuf::from(format!("/proc/self/fd/{}", file.as_raw_fd()));
        write_atomic(&named, |w| Ok(w.write_all(b"k,y\n")?)).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"k,y\n");
        drop(file);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_stream_is_created_only_as_a_regular_file() {
        let dir = scratch("stream");
        let link = dir.join("plant.rows");
        std::os::unix::fs::symlink("/dev/null", &link).unwrap();
        let err = format!("{:#}", create_in_place(&link).unwrap_err());
        assert!(err.contains("plant.rows") && err.contains("character device"), "{err}");
        let path = dir.join("observer.rows");
        std::fs::write(&path, "old").unwrap();
        create_in_place(&path).unwrap().write_all(b"new").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
