//! A process's line in `/proc/<pid>/stat`: whether it runs, and when it started (which tells it
//! from a later process given the same id: ids are reused).

use std::io::Read;

/// The most of `/proc/<pid>/stat` read: the line is a few hundred bytes (its `comm` at most 64).
const STAT_BYTES: u64 = 4096;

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
    fn a_name_with_parentheses_and_spaces_does_not_shift_the_fields() {
        let line = "42 (a) b (c)) Z 1 42 42 0 -1 4194560 0 0 0 0 0 0 0 0 20 0 1 0 777 0 0";
        assert_eq!(parse(line), Some(Stat { state: 'Z', start: 777 }));
        assert!(!parse(line).unwrap().runs());
        assert_eq!(parse("42 (cut short) S 1 2"), None);
        assert_eq!(parse("no parenthesis"), None);
    }
}
