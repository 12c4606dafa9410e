//! A run's isolation domain, [`RunScope`], in the user's private runtime directory
//! ([`runtime_dir`]): its run id, checked against the longest one whose iceoryx2 files fit there
//! ([`max_run_id_len`]) whatever the backend, and the names the run's files take there.

use std::io;
use std::path::{Path, PathBuf};

use crate::Error;

/// The environment variable that sets the private runtime directory (see [`runtime_dir`]).
pub const RUNTIME_DIR_VAR: &str = "ETCNET_RUNTIME_DIR";

/// The user's private runtime directory, under which every run has its iceoryx2 root path
/// (`<dir>/<run id>/`) and its launcher files: `$ETCNET_RUNTIME_DIR` if set, else
/// `/tmp/etcnet-<uid>`. Created `0700` if missing; refused (naming the path and why) unless it
/// is a real directory (not a symlink), owned by this user and closed to everyone else, so that
/// another local user can neither plant it nor read, rename or remove what a run keeps there.
/// If another user has planted `/tmp/etcnet-<uid>`, the directory is `$XDG_RUNTIME_DIR/etcnet`
/// or else `$HOME/.etcnet-run` (the same for every process of the user), said once on stderr.
pub fn runtime_dir() -> Result<PathBuf, Error> {
    if let Some(d) = std::env::var_os(RUNTIME_DIR_VAR) {
        let dir = PathBuf::from(d);
        private_dir(&dir)?;
        return Ok(dir);
    }
    let fallback = match std::env::var_os("XDG_RUNTIME_DIR").filter(|d| !d.is_empty()) {
        Some(d) => Some(PathBuf::from(d).join("etcnet")),
        None => {
            std::env::var_os("HOME").filter(|d| !d.is_empty()).map(|d| PathBuf::from(d).join(".etcnet-run"))
        }
    };
    let default = PathBuf::from(format!("/tmp/etcnet-{}", effective_uid()));
    let (dir, refused) = choose(default, fallback)?;
    if let Some(e) = refused {
        static SAID: std::sync::Once = std::sync::Once::new();
        SAID.call_once(|| eprintln!("etcnet: {e}; using {} instead", dir.display()));
    }
    Ok(dir)
}

/// `default` if it is a private directory, else `fallback` with why `default` was refused.
fn choose(default: PathBuf, fallback: Option<PathBuf>) -> Result<(PathBuf, Option<Error>), Error> {
    let refused = match private_dir(&default) {
        Ok(()) => return Ok((default, None)),
        Err(e) => e,
    };
    let Some(fallback) = fallback else { return Err(refused) };
    private_dir(&fallback)?;
    Ok((fallback, Some(refused)))
}

pub(crate) fn effective_uid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// Creates `dir` (mode `0700`) if missing, then checks that it is safe to keep a run's files in.
pub fn private_dir(dir: &Path) -> Result<(), Error> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
    let unsafe_dir = |why: String| Error::UnsafeDir { path: dir.to_owned(), why };
    match std::fs::DirBuilder::new().mode(0o700).create(dir) {
        Ok(()) => {}
        Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(unsafe_dir(format!("cannot create it: {e}"))),
    }
    let m = std::fs::symlink_metadata(dir).map_err(|e| unsafe_dir(format!("cannot look at it: {e}")))?;
    if m.file_type().is_symlink() {
        return Err(unsafe_dir("it is a symbolic link".into()));
    }
    if !m.is_dir() {
        return Err(unsafe_dir("it is not a directory".into()));
    }
    if m.uid() != effective_uid() {
        return Err(unsafe_dir(format!(
            "it belongs to uid {}, not to this user (uid {})",
            m.uid(),
            effective_uid()
        )));
    }
    let mode = m.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(unsafe_dir(format!("its mode is {mode:o}: others may use it (expected 700)")));
    }
    Ok(())
}

/// The longest run id whose iceoryx2 files fit under `dir`. iceoryx2 puts each wake-up
/// listener's Unix datagram socket at `<root_path><prefix><port id, up to 39 digits>.event`, and
/// a socket path must fit in `sun_path` (108 bytes including the NUL); the root path
/// (`<dir>/<run id>/`) and the prefix both hold the run id.
pub fn max_run_id_len(dir: &Path) -> usize {
    let fixed =
        dir.as_os_str().len() + "/".len() + "/".len() + PREFIX_HEAD.len() + "_".len() + 39 + ".event".len();
    107usize.saturating_sub(fixed) / 2
}

const PREFIX_HEAD: &str = "etcnet_";

/// One run: the isolation domain shared by all processes of that run.
///
/// All iceoryx2 files of the run carry the prefix [`RunScope::prefix`] (in `/dev/shm`) or
/// live under [`RunScope::root_path`], so runs with different ids never see each other.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunScope {
    run_id: String,
    /// The user's private runtime directory ([`runtime_dir`]).
    dir: PathBuf,
}

impl RunScope {
    /// Scope for `run_id` in the user's [`runtime_dir`]. The id must match
    /// `[A-Za-z0-9_-]{1,max}` ([`max_run_id_len`]; 19 in `/tmp/etcnet-0`), else
    /// [`Error::BadRunId`].
    pub fn new(run_id: &str) -> Result<Self, Error> {
        let dir = runtime_dir()?;
        let max = max_run_id_len(&dir);
        let valid = (1..=max).contains(&run_id.len())
            && run_id.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if !valid {
            return Err(Error::BadRunId { id: run_id.to_owned(), max });
        }
        Ok(Self { run_id: run_id.to_owned(), dir })
    }

    /// The longest run id in this scope's runtime directory.
    pub fn max_run_id_len(&self) -> usize {
        max_run_id_len(&self.dir)
    }

    /// A private directory of the run's own for files beside iceoryx2's (the launcher's
    /// reports): `<runtime dir>/<run id>.run/`, created `0700`.
    pub fn files_dir(&self) -> Result<PathBuf, Error> {
        let dir = self.dir.join(format!("{}.run", self.run_id));
        private_dir(&dir)?;
        Ok(dir)
    }

    /// The run id.
    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// File-name prefix of all the run's iceoryx2 resources: `etcnet_<run_id>_`.
    pub fn prefix(&self) -> String {
        format!("{PREFIX_HEAD}{}_", self.run_id)
    }

    /// The run's iceoryx2 root directory: `<runtime dir>/<run_id>/`.
    pub fn root_path(&self) -> PathBuf {
        self.dir.join(&self.run_id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("etcnet-priv-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let _ = std::fs::remove_file(&d);
        d
    }

    #[test]
    fn a_planted_default_falls_back_to_the_private_directory_and_says_why() {
        let planted = scratch("planted");
        std::fs::create_dir(&planted).unwrap();
        std::fs::set_permissions(&planted, std::fs::Permissions::from_mode(0o777)).unwrap();
        let own = scratch("own");
        let (dir, refused) = choose(planted.clone(), Some(own.clone())).unwrap();
        assert_eq!(dir, own);
        assert!(refused.unwrap().to_string().contains("its mode is 777"));
        assert_eq!(std::fs::metadata(&own).unwrap().permissions().mode() & 0o777, 0o700);
        // A private default is kept; with no fallback a planted one is refused.
        assert_eq!(choose(own.clone(), None).unwrap().0, own);
        assert!(choose(planted.clone(), None).unwrap_err().to_string().contains("its mode is 777"));
        std::fs::remove_dir(&planted).unwrap();
        std::fs::remove_dir(&own).unwrap();
    }

    #[test]
    fn a_missing_runtime_dir_is_made_private() {
        let d = scratch("new");
        private_dir(&d).unwrap();
        assert_eq!(std::fs::metadata(&d).unwrap().permissions().mode() & 0o777, 0o700);
        std::fs::remove_dir(&d).unwrap();
    }

    #[test]
    fn a_planted_open_foreign_or_linked_runtime_dir_is_refused() {
        let open = scratch("open");
        std::fs::create_dir(&open).unwrap();
        std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o777)).unwrap();
        assert!(private_dir(&open).unwrap_err().to_string().contains("its mode is 777"));

        let link = scratch("link");
        std::os::unix::fs::symlink(&open, &link).unwrap();
        assert!(private_dir(&link).unwrap_err().to_string().contains("symbolic link"));

        let file = scratch("file");
        std::fs::write(&file, b"").unwrap();
        assert!(private_dir(&file).unwrap_err().to_string().contains("not a directory"));

        if effective_uid() == 0 {
            let foreign = scratch("foreign");
            std::fs::DirBuilder::new().create(&foreign).unwrap();
            std::fs::set_permissions(&foreign, std::fs::Permissions::from_mode(0o700)).unwrap();
            std::os::unix::fs::chown(&foreign, Some(4242), None).unwrap();
            assert!(private_dir(&foreign).unwrap_err().to_string().contains("belongs to uid 4242"));
            std::fs::remove_dir(&foreign).unwrap();
        }
        for p in [&link, &file] {
            std::fs::remove_file(p).unwrap();
        }
        std::fs::remove_dir(&open).unwrap();
    }

    #[test]
    fn the_longest_run_id_fits_the_socket_path() {
        let dir = Path::new("/tmp/etcnet-0");
        let max = max_run_id_len(dir);
        assert_eq!(max, 19);
        let path = format!(
            "{}/{}/{PREFIX_HEAD}{}_{}.event",
            dir.display(),
            "x".repeat(max),
            "x".repeat(max),
            "9".repeat(39)
        );
        assert!(path.len() <= 107, "{} bytes", path.len());
    }
}
