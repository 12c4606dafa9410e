//! Output files written whole or not at all. A file is written beside its final name under a
//! hidden temporary one, synced, and renamed over the final name only once complete: a full
//! disk, a failed write or a crash never leaves a partial file under the final name (nor
//! destroys the file that was there). A failed write removes its temporary; only a process
//! killed mid-write leaves one (`.NAME.PID.N.tmp`, beside `NAME`).
//!
//! A path that exists and is neither a regular file nor a directory (`/dev/stdout`, a pipe, a
//! terminal) is written in place: there is no file to rename over.

use std::ffi::OsString;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::{Context, Result, bail};

/// Writes the file `path` with `write`, all or nothing (see the module's doc). An error from
/// `write` is returned with the path, and nothing is left under `path` or beside it.
pub fn write_atomic<T>(path: &Path, write: impl FnOnce(&mut AtomicFile) -> Result<T>) -> Result<T> {
    let mut file = AtomicFile::create(path)?;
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
    /// if any.
    pub fn create(path: &Path) -> Result<AtomicFile> {
        let existing = std::fs::metadata(path).ok();
        if let Some(m) = &existing {
            if m.is_dir() {
                bail!("cannot write {}: it is a directory", path.display());
            }
            if !m.is_file() {
                let file = OpenOptions::new()
                    .write(true)
                    .open(path)
                    .with_context(|| format!("cannot open {}", path.display()))?;
                return Ok(AtomicFile { path: path.into(), temp: None, out: BufWriter::new(file) });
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
            match OpenOptions::new().write(true).create_new(true).open(&temp) {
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
        if let Some(m) = existing {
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
        use std::os::unix::fs::PermissionsExt;
        let dir = scratch("mode");
        let path = dir.join("private.json");
        std::fs::write(&path, "old").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        write_atomic(&path, |w| Ok(w.write_all(b"new")?)).unwrap();
        assert_eq!(std::fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o600);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
