//! A process's line in `/proc/<pid>/stat`: whether it runs, and when it started (which tells it
//! from a later process given the same id: ids are reused).

use std::io::Read;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// The most of `/proc/<pid>/stat` read: the line is a few hundred bytes (its `comm` at most 64).
const STAT_BYTES: u64 = 4096;

/// The most of `/proc/stat` read: `btime` comes after a line per CPU and the interrupt counts.
const PROC_STAT_BYTES: u64 = 1 << 20;

/// What `/proc/<pid>/stat` says of a process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stat {
    /// Its state (`R`, `S`, ... `Z` for a zombie not yet reaped, `X` dead).
    pub state: char,
    /// When it started, in clock ticks since boot (field 22).
    pub start: u64,
}

impl Stat {
    /// It exists and has not ended (a zombie has).
    pub fn runs(&self) -> bool {
        !matches!(self.state, 'Z' | 'X')
    }

    /// When it started by the wall clock, to within a second at worst and never later than it
    /// did: the boot time (`btime` of `/proc/stat`, whole seconds, rounded down) and the ticks
    /// since. `None` if `/proc/stat` cannot be read.
    pub fn started(&self) -> Option<SystemTime> {
        // SAFETY: sysconf only reads a configuration value.
        let hz = u64::try_from(unsafe { libc::sysconf(libc::_SC_CLK_TCK) }).ok().filter(|&hz| hz > 0)?;
        let mut text = String::new();
        std::fs::File::open("/proc/stat").ok()?.take(PROC_STAT_BYTES).read_to_string(&mut text).ok()?;
        let boot: u64 = text.lines().find_map(|l| l.strip_prefix("btime "))?.trim().parse().ok()?;
        let since =
            Duration::from_secs(self.start / hz) + Duration::from_nanos(self.start % hz * 1_000_000_000 / hz);
        Some(UNIX_EPOCH + Duration::from_secs(boot) + since)
    }
}

/// Process `pid`'s stat, if there is such a process.
pub fn stat(pid: u32) -> Option<Stat> {
    let mut line = String::new();
    std::fs::File::open(format!("/proc/{pid}/stat")).ok()?.take(STAT_BYTES).read_to_string(&mut line).ok()?;
    parse(&line)
}

/// `pid (comm) state ...`: comm may hold anything, parentheses and spaces too, so the fields are
/// counted after its last `)`: the state is the first of them, the start time the 20th.
fn parse(line: &str) -> Option<Stat> {
    let mut fields = line.rsplit_once(')')?.1.split_whitespace();
    let state = fields.next()?.chars().next()?;
    let start = fields.nth(18)?.parse().ok()?;
    Some(Stat { state, start })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_runs_and_keeps_its_start_time() {
        let me = stat(std::process::id()).expect("this process's stat");
        assert!(me.runs());
        assert_eq!(stat(std::process::id()).map(|s| s.start), Some(me.start));
    }

    #[test]
    fn a_process_started_now_started_within_a_second_before_now_by_the_wall_clock() {
        let before = SystemTime::now();
        let mut child = std::process::Command::new("sleep").arg("30").spawn().unwrap();
        let started = stat(child.id()).and_then(|s| s.started());
        let after = SystemTime::now();
        child.kill().unwrap();
        child.wait().unwrap();
        let started = started.expect("the child's start time");
        assert!(started <= after, "{started:?} after {after:?}");
        assert!(started + Duration::from_millis(1100) >= before, "{started:?} long before {before:?}");
    }

    #[test]
    fn a_name_with_parentheses_and_spaces_does_not_shift_the_fields() {
        let line = "42 (a) b (c)) Z 1 42 42 0 -1 4194560 0 0 0 0 0 0 0 0 20 0 1 0 777 0 0";
        assert_eq!(parse(line), Some(Stat { state: 'Z', start: 777 }));
        assert!(!parse(line).unwrap().runs());
        assert_eq!(parse("42 (cut short) S 1 2"), None);
        assert_eq!(parse("no parenthesis"), None);
    }
}
