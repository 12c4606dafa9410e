//! SIGINT and SIGTERM as a request to stop: the first sets a flag that the work checks at its
//! next step or wait, so that a command ends within moments with its message, its report and
//! its files; a second signal terminates at once.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, LazyLock, Once};

static FLAG: LazyLock<Arc<AtomicBool>> = LazyLock::new(|| Arc::new(AtomicBool::new(false)));

/// The process's stop flag, with the handlers of SIGINT and SIGTERM installed (once).
pub fn flag() -> &'static AtomicBool {
    static INSTALL: Once = Once::new();
    INSTALL.call_once(|| {
        for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
            let installed = signal_hook::flag::register_conditional_default(sig, Arc::clone(&FLAG))
                .and_then(|_| signal_hook::flag::register(sig, Arc::clone(&FLAG)));
            if let Err(e) = installed {
                eprintln!("cannot install the handler of signal {sig}: {e}");
            }
        }
    });
    &FLAG
}

/// Whether a stop was requested.
pub fn requested() -> bool {
    FLAG.load(Ordering::Relaxed)
}
