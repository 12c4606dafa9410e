//! SIGINT and SIGTERM as a request to stop: the first sets a flag that the work checks at its
//! next step or wait, so that a command ends within moments with its message, its report and
//! its files; a second signal terminates at once.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, LazyLock, Once};

use nix::sys::signal::{SigSet, SigmaskHow, Signal};

static FLAG: LazyLock<Arc<AtomicBool>> = LazyLock::new(|| Arc::new(AtomicBool::new(false)));

/// The process's stop flag, with the handlers of SIGINT and SIGTERM installed (once; before the
/// command starts threads of its own).
///
/// A signal's handler is two actions, the default action if the flag is already set, then the
/// flag set, and the kernel sees the signal caught from the first. So that a signal that comes
/// between the two is not lost (then neither action would take it: the command would go on),
/// both signals are blocked in this thread while they are installed, and come once both are.
pub fn flag() -> &'static AtomicBool {
    static INSTALL: Once = Once::new();
    INSTALL.call_once(|| {
        let both = SigSet::from_iter([Signal::SIGTERM, Signal::SIGINT]);
        let before = both.thread_swap_mask(SigmaskHow::SIG_BLOCK);
        for sig in both.iter() {
            let sig = sig as i32;
            let installed = signal_hook::flag::register_conditional_default(sig, Arc::clone(&FLAG))
                .and_then(|_| signal_hook::flag::register(sig, Arc::clone(&FLAG)));
            if let Err(e) = installed {
                eprintln!("cannot install the handler of signal {sig}: {e}");
            }
        }
        match before {
            Ok(mask) => {
                if let Err(e) = mask.thread_set_mask() {
                    eprintln!("cannot unblock SIGINT and SIGTERM after installing their handlers: {e}");
                }
            }
            Err(e) => eprintln!("cannot block SIGINT and SIGTERM while installing their handlers: {e}"),
        }
    });
    &FLAG
}

/// Whether a stop was requested.
pub fn requested() -> bool {
    FLAG.load(Ordering::Relaxed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn installing_the_handlers_leaves_the_thread_s_signal_mask_as_it_was() {
        // In a thread of its own: its mask starts as the test harness's, SIGTERM is blocked in it
        // before, SIGINT is not.
        std::thread::spawn(|| {
            SigSet::from_iter([Signal::SIGTERM]).thread_block().unwrap();
            flag();
            let after = SigSet::thread_get_mask().unwrap();
            assert!(after.contains(Signal::SIGTERM), "blocked before, blocked after");
            assert!(!after.contains(Signal::SIGINT), "not blocked before, not after");
            assert!(!requested());
        })
        .join()
        .unwrap();
    }
}
