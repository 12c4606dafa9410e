//! Where the threads of a fleet on a limited medium meet at each step: each hands in its loops'
//! claims, the last to come arbitrates the frames of every loop with the medium's [`Arbiter`]
//! and wakes the others, and each takes its loops' grants. One lock and one wake-up a thread a
//! step, whatever the number of loops.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Condvar, Mutex, MutexGuard, PoisonError};

use proto::medium::{MediumConfig, Overflow};
use transport::medium::{Arbiter, Claim};

use super::{LoopResult, Member};

/// A loop's state is asked of the memory ([`Member::prefetch`]) this many loops before its turn
/// in a step's pass: by then the walk over thousands of loops has long pushed it out of the
/// cache. (1 to 4 measured alike; without it a pass took 1.15-1.2 times as long.)
const AHEAD: usize = 2;

/// The fleet's threads at their meeting point.
pub(super) struct Meeting {
    threads: usize,
    overflow: Overflow,
    step: Mutex<Step>,
    arbitrated: Condvar,
}

/// What the threads share at a step.
struct Step {
    arbiter: Arbiter,
    /// Every loop's claim and grant, in the fleet's order.
    claims: Vec<Claim>,
    grants: Vec<usize>,
    /// Threads that have handed in their claims for this step, and their loops still running.
    arrived: usize,
    running: usize,
    /// Steps arbitrated: a thread waits for this to move on.
    done: u64,
    /// No loop runs any more.
    over: bool,
    /// A thread panicked: the others give up rather than wait for it.
    broken: bool,
}

impl Meeting {
    /// `threads` threads meeting over `loops` loops on `medium`.
    pub(super) fn new(threads: usize, loops: usize, medium: &MediumConfig) -> Self {
        let none = Claim { waiting: 0, margin: 0.0 };
        Self {
            threads,
            overflow: medium.overflow,
            step: Mutex::new(Step {
                arbiter: Arbiter::new(medium.protocol, medium.capacity),
                claims: vec![none; loops],
                grants: Vec::with_capacity(loops),
                arrived: 0,
                running: 0,
                done: 0,
                over: false,
                broken: false,
            }),
            arbitrated: Condvar::new(),
        }
    }

    pub(super) fn threads(&self) -> usize {
        self.threads
    }

    /// A panic elsewhere while the step was held leaves it as it was.
    fn lock(&self) -> MutexGuard<'_, Step> {
        self.step.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// One thread's share of the loops, the fleet's loops `first..` (already advanced to their
    /// first tick), run step by step with the other threads' until every loop has ended;
    /// `progress` is told of each step's loop-steps by the thread that arbitrated it. Once
    /// `stop` is set, every thread ends at the same step.
    pub(super) fn run(
        &self,
        first: usize,
        mut members: Vec<Member>,
        progress: &impl Fn(u64),
        stop: &AtomicBool,
    ) -> Vec<LoopResult> {
        let _breaker = Breaker(self);
        // One pass over the loops a step: each is granted, runs to its next tick and makes its
        // next claim while its state is in the cache (a loop that has ended claims nothing more),
        // the state of the loop `AHEAD` on already asked for.
        let mut claims: Vec<Claim> = members.iter_mut().map(Member::claim).collect();
        let mut running = members.iter().filter(|m| !m.ended).count();
        let mut grants = Vec::with_capacity(members.len());
        while !self.meet(first, &claims, running, &mut grants, progress, stop) {
            running = 0;
            for j in 0..members.len() {
                if let Some(next) = members.get(j + AHEAD) {
                    next.prefetch();
                }
                let m = &mut members[j];
                if !m.ended {
                    m.grant(grants[j], self.overflow);
                    claims[j] = m.claim();
                    running += usize::from(!m.ended);
                }
            }
        }
        members.into_iter().map(Member::result).collect()
    }

    /// Hands in `claims` (of the loops `first..`, `running` of them still running) and waits
    /// for the step's arbitration, arbitrating it if this thread is the last to come; then
    /// `grants` holds the loops' grants. True once no loop of the fleet runs any more, or the
    /// arbitrating thread saw `stop` set.
    fn meet(
        &self,
        first: usize,
        claims: &[Claim],
        running: usize,
        grants: &mut Vec<usize>,
        progress: &impl Fn(u64),
        stop: &AtomicBool,
    ) -> bool {
        let mut step = self.lock();
        let ours = first..first + claims.len();
        step.claims[ours.clone()].copy_from_slice(claims);
        step.running += running;
        step.arrived += 1;
        let done = step.done;
        if step.arrived == self.threads {
            let running = std::mem::take(&mut step.running);
            step.arrived = 0;
            step.over = running == 0 || stop.load(Ordering::Relaxed);
            if !step.over {
                let Step { arbiter, claims, grants, .. } = &mut *step;
                arbiter.arbitrate(claims, grants);
                progress(running as u64);
            }
            step.done += 1;
            self.arbitrated.notify_all();
        }
        while step.done == done && !step.broken {
            step = self.arbitrated.wait(step).unwrap_or_else(PoisonError::into_inner);
        }
        assert!(!step.broken, "another thread of the fleet panicked");
        if step.over {
            return true;
        }
        grants.clear();
        grants.extend_from_slice(&step.grants[ours]);
        false
    }
}

/// Tells the other threads when this one panics, so that none waits for it for ever.
struct Breaker<'a>(&'a Meeting);

impl Drop for Breaker<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.lock().broken = true;
            self.0.arbitrated.notify_all();
        }
    }
}
