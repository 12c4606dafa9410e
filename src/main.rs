//! The `etcnet` command line.

mod cli;

fn main() -> std::process::ExitCode {
    #[cfg(feature = "zenoh")]
    if std::env::var_os(transport::zenoh::RUNTIME_ENV).is_none() {
        // SAFETY: the first thing the process does, before it starts a thread: nothing reads or
        // writes the environment meanwhile. Every process etcnet starts inherits it.
        unsafe { std::env::set_var(transport::zenoh::RUNTIME_ENV, transport::zenoh::RUNTIME) };
    }
    cli::main()
}
