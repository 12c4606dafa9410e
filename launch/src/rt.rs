//! Real-time knobs of a node, as robotics middleware offers them (ROS 2 `realtime_tools`,
//! `dora daemon --rt`): a SCHED_FIFO priority, CPU affinity and locked memory. Each is applied
//! once the node has connected, before its first step, and reported as it took effect: a knob the system
//! refuses (no permission) is a warning and a line of the report, never a silent no-op and never
//! a crash.

use serde::{Deserialize, Serialize};

/// The knobs asked for (`--rt-priority`, `--cpus`, `--lock-memory`).
#[derive(Debug, Clone, PartialEq)]
pub struct Knobs {
    /// SCHED_FIFO at this priority (1 to 99; needs CAP_SYS_NICE or root).
    pub rt_priority: Option<i32>,
    /// Pin the node to these CPUs.
    pub cpus: Option<Cpus>,
    /// Lock the node's memory (mlockall, current and future pages).
    pub lock_memory: bool,
}

/// A CPU list, `0,2-3`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Cpus(pub Vec<usize>);

impl std::fmt::Display for Cpus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let list: Vec<String> = self.0.iter().map(usize::to_string).collect();
        f.write_str(&list.join(","))
    }
}

/// Parses `0,2-3` into `[0, 2, 3]`.
pub fn parse_cpus(s: &str) -> Result<Cpus, String> {
    let mut cpus = Vec::new();
    for part in s.split(',') {
        // Each number is checked before a range is expanded: `0-4294967295` is refused, not
        // a list of four billion CPUs.
        let num = |t: &str| {
            let c = t
                .trim()
                .parse::<usize>()
                .map_err(|_| format!("bad CPU `{t}` in `{s}` (expected e.g. 0,2-3)"))?;
            if c >= libc::CPU_SETSIZE as usize {
                return Err(format!(
                    "CPU {c} in `{s}` is past the largest CPU number {}",
                    libc::CPU_SETSIZE - 1
                ));
            }
            Ok(c)
        };
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (num(a)?, num(b)?);
                if a > b {
                    return Err(format!("bad CPU range `{part}` in `{s}`"));
                }
                cpus.extend(a..=b);
            }
            None => cpus.push(num(part)?),
        }
    }
    Ok(Cpus(cpus))
}

/// How one knob went.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Knob {
    /// `SCHED_FIFO 50`, `cpus 1`, `mlockall`.
    pub knob: String,
    /// Whether it took effect.
    pub applied: bool,
    /// What the system said (the state read back, or why it refused).
    pub detail: String,
}

impl std::fmt::Display for Knob {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let how = if self.applied { "applied" } else { "REFUSED" };
        write!(f, "{} {how} ({})", self.knob, self.detail)
    }
}

/// Applies the knobs to this process and says how each went (a refusal is also logged as a
/// warning). Call it once the node's memory is set up (its transport connected): pages are
/// locked first, and the priority raised last, so that no set-up work (page faults, the shared
/// memory's creation) runs at real-time priority and starves the kernel's own threads.
pub fn apply(args: &Knobs) -> Vec<Knob> {
    let mut knobs = Vec::new();
    if args.lock_memory {
        knobs.push(lock_memory());
    }
    if let Some(cpus) = &args.cpus {
        knobs.push(affinity(cpus));
    }
    if let Some(p) = args.rt_priority {
        knobs.push(fifo(p));
    }
    for k in knobs.iter().filter(|k| !k.applied) {
        tracing::warn!("real-time knob refused: {k}");
    }
    knobs
}

fn errno() -> String {
    std::io::Error::last_os_error().to_string()
}

fn affinity(cpus: &Cpus) -> Knob {
    let knob = format!("cpus {cpus}");
    // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET stays within it (checked at parse).
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    for &c in &cpus.0 {
        // SAFETY: `c` is below CPU_SETSIZE (checked at parse), so within `set`.
        unsafe { libc::CPU_SET(c, &mut set) };
    }
    // SAFETY: pid 0 is this thread's process; `set` is a valid cpu_set_t of the size given.
    if unsafe { libc::sched_setaffinity(0, size_of::<libc::cpu_set_t>(), &set) } != 0 {
        return Knob { knob, applied: false, detail: errno() };
    }
    // SAFETY: a zeroed cpu_set_t is the empty set.
    let mut now: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: as above, reading the mask back.
    unsafe { libc::sched_getaffinity(0, size_of::<libc::cpu_set_t>(), &mut now) };
    // SAFETY: every `c` is below CPU_SETSIZE, so within `now`.
    let allowed: Vec<usize> =
        (0..libc::CPU_SETSIZE as usize).filter(|&c| unsafe { libc::CPU_ISSET(c, &now) }).collect();
    Knob { knob, applied: allowed == cpus.0, detail: format!("allowed now: {}", Cpus(allowed)) }
}

fn fifo(priority: i32) -> Knob {
    let knob = format!("SCHED_FIFO {priority}");
    let param = libc::sched_param { sched_priority: priority };
    // SAFETY: pid 0 is this process; `param` is a valid sched_param.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
        return Knob { knob, applied: false, detail: format!("{} (needs CAP_SYS_NICE or root)", errno()) };
    }
    // SAFETY: reading this process's policy back.
    let policy = unsafe { libc::sched_getscheduler(0) };
    Knob {
        knob,
        applied: policy == libc::SCHED_FIFO,
        detail: format!("policy now {policy} (SCHED_FIFO = {})", libc::SCHED_FIFO),
    }
}

fn lock_memory() -> Knob {
    let knob = "mlockall".to_string();
    // SAFETY: mlockall takes flags only.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
        return Knob {
            knob,
            applied: false,
            detail: format!("{} (needs CAP_IPC_LOCK or a large enough RLIMIT_MEMLOCK)", errno()),
        };
    }
    Knob { knob, applied: true, detail: "current and future pages locked".into() }
}

/// Puts the calling thread under SCHED_IDLE, for work that must never take a CPU from the run's
/// nodes (the live view's encoding and serving): a node that wakes preempts it at once (a nice
/// value, even 19, lets the thread finish its slice first, which delays the node's every
/// wake-up on a busy machine), and on a machine the nodes keep busy it gets what they leave,
/// never starving outright (the scheduler still gives it a small weight). The policy is per
/// thread on Linux, and any thread may lower itself. Refused, it is a warning.
pub fn background() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: pid 0 is the calling thread; `param` is a valid sched_param (0, as SCHED_IDLE needs).
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) } != 0 {
        tracing::warn!("could not put a background thread under SCHED_IDLE: {}", errno());
    }
}

/// The calling thread's scheduling policy (`libc::SCHED_IDLE`, `libc::SCHED_OTHER`, ...).
pub fn policy() -> i32 {
    // SAFETY: pid 0 is the calling thread.
    unsafe { libc::sched_getscheduler(0) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_background_thread_is_lowered_alone() {
        let before = policy();
        let lowered = std::thread::spawn(|| {
            background();
            policy()
        });
        assert_eq!(lowered.join().unwrap(), libc::SCHED_IDLE);
        assert_eq!(policy(), before, "the thread that spawned it keeps its policy");
        assert_ne!(before, libc::SCHED_IDLE);
    }

    #[test]
    fn cpu_lists_parse_and_bad_ones_name_the_part() {
        assert_eq!(parse_cpus("0,2-3").unwrap(), Cpus(vec![0, 2, 3]));
        assert_eq!(parse_cpus("1").unwrap().to_string(), "1");
        assert!(parse_cpus("0,x").unwrap_err().contains("`x`"));
        assert!(parse_cpus("3-1").unwrap_err().contains("`3-1`"));
        assert!(parse_cpus("99999").unwrap_err().contains("largest CPU"));
        // A huge range is refused before it is expanded (it used to take 34 GB, or panic).
        assert!(parse_cpus("0-4294967295").unwrap_err().contains("CPU 4294967295"));
        assert!(parse_cpus("0-18446744073709551615").unwrap_err().contains("largest CPU"));
    }

    #[test]
    fn sched_fifo_is_applied_and_read_back_or_refused_with_the_reason() {
        let k = fifo(5);
        // SAFETY: geteuid has no preconditions.
        if unsafe { libc::geteuid() } == 0 {
            assert!(k.applied, "{k}");
            assert!(k.detail.contains(&format!("policy now {}", libc::SCHED_FIFO)), "{k}");
        } else {
            assert!(!k.applied && k.detail.contains("CAP_SYS_NICE"), "{k}");
        }
        // Back to the ordinary policy, so that nothing else in this test binary runs at FIFO.
        let param = libc::sched_param { sched_priority: 0 };
        // SAFETY: this thread, a valid sched_param.
        assert_eq!(unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) }, 0);
    }
}
