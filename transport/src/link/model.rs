//! The draws of one channel's loss, sans-I/O: a function of the seed, the channel and the step
//! only, whatever the traffic.
//!
//! Each channel draws from its own ChaCha8 stream ([`rand_chacha::ChaCha8Rng`], seeded with
//! `link.seed` as 8 little-endian bytes and 24 zero bytes, stream number [`stream`] of the
//! channel): two `u64` per step `k = 0, 1, 2, ...`, whether a frame is sent at that step or not.
//! The first moves the Gilbert-Elliott chain (good to bad when `t < p_gb`, bad to good when
//! `t < p_bg`; the chain starts good before step 0), the second decides the loss of a frame of
//! that step (lost when `l < p`, `p` the loss of the state the chain is in). Both are taken to
//! `[0, 1)` as `(x >> 11) 2^-53`. So a seed means the same losses on every machine, one channel's
//! traffic never shifts another's draws, and the event-triggered run and its time-triggered
//! baseline meet the same losses step for step.

use proto::Channel;
use proto::link::{Burst, ChannelLink};
use rand_chacha::ChaCha8Rng;
use rand_core::{Rng, SeedableRng};

/// The ChaCha8 stream number of a channel's draws (fixed here, apart from the enum's order).
pub fn stream(channel: Channel) -> u64 {
    match channel {
        Channel::Output => 1,
        Channel::Event => 2,
        Channel::Control => 3,
        Channel::SimClock => 4,
        Channel::Start => 5,
        Channel::ClockObserver => 6,
        Channel::ClockController => 7,
        Channel::ClockReply => 8,
    }
}

/// `x` to `[0, 1)`, with all 53 bits of an `f64` mantissa.
fn unit(x: u64) -> f64 {
    (x >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// One channel's loss process.
#[derive(Debug, Clone)]
pub struct Losses {
    rng: ChaCha8Rng,
    good: f64,
    burst: Option<Burst>,
    bad: bool,
    /// The step the chain and `draw` are at, once drawn.
    step: Option<u64>,
    /// The loss draw of `step`.
    draw: f64,
}

impl Losses {
    pub fn new(seed: u64, channel: Channel, link: &ChannelLink) -> Self {
        let mut key = [0u8; 32];
        key[..8].copy_from_slice(&seed.to_le_bytes());
        let mut rng = ChaCha8Rng::from_seed(key);
        rng.set_stream(stream(channel));
        Self { rng, good: link.loss, burst: link.burst.clone(), bad: false, step: None, draw: 0.0 }
    }

    /// Moves the chain to step `k` (drawing for every step up to it) and says whether a frame of
    /// step `k` is lost. Steps go forward only: a `k` already passed is decided by the draws of
    /// the step the chain is at.
    pub fn lost(&mut self, k: u64) -> bool {
        while self.step.is_none_or(|s| s < k) {
            let t = unit(self.rng.next_u64());
            self.draw = unit(self.rng.next_u64());
            if let Some(b) = &self.burst {
                self.bad = if self.bad { t >= b.p_bg } else { t < b.p_gb };
            }
            self.step = Some(self.step.map_or(0, |s| s + 1));
        }
        let p = match (&self.burst, self.bad) {
            (Some(b), true) => b.loss,
            _ => self.good,
        };
        self.draw < p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn link(loss: f64, burst: Option<Burst>) -> ChannelLink {
        ChannelLink { loss, burst, ..ChannelLink::default() }
    }

    fn pattern(seed: u64, channel: Channel, l: &ChannelLink, steps: u64) -> Vec<bool> {
        let mut m = Losses::new(seed, channel, l);
        (0..steps).map(|k| m.lost(k)).collect()
    }

    /// The first draws of seed 7 on the event channel, as ChaCha8 gives them: pinned so that a
    /// change of crate, algorithm or mapping shows (the same on every machine).
    #[test]
    fn a_seed_means_the_same_draws_everywhere() {
        let mut key = [0u8; 32];
        key[..8].copy_from_slice(&7u64.to_le_bytes());
        let mut rng = ChaCha8Rng::from_seed(key);
        rng.set_stream(2);
        let first: Vec<u64> = (0..2).map(|_| rng.next_u64()).collect();
        let mut again = ChaCha8Rng::from_seed(key);
        again.set_stream(2);
        assert_eq!(first, [again.next_u64(), again.next_u64()]);
        assert_eq!(first, PINNED);
        // Step 0's loss draw is the second u64: lost at p just above it, kept at p equal to it.
        let l = unit(PINNED[1]);
        assert!(Losses::new(7, Channel::Event, &link(l + 1e-12, None)).lost(0));
        assert!(!Losses::new(7, Channel::Event, &link(l, None)).lost(0));
    }

    const PINNED: [u64; 2] = [0x02cb_d593_b9e2_935b, 0x31c3_ac8d_df9d_3d29];

    #[test]
    fn the_extremes_lose_nothing_and_everything() {
        assert!(pattern(1, Channel::Control, &link(0.0, None), 1000).iter().all(|&l| !l));
        assert!(pattern(1, Channel::Control, &link(1.0, None), 1000).iter().all(|&l| l));
    }

    #[test]
    fn bernoulli_losses_come_at_their_rate() {
        let lost = pattern(3, Channel::Event, &link(0.3, None), 100_000).iter().filter(|&&l| l).count();
        // 100000 draws at p = 0.3: the standard deviation is 145 frames; 5 of them either way.
        assert!((29_275..=30_725).contains(&lost), "{lost}");
    }

    #[test]
    fn the_draws_of_a_step_do_not_depend_on_the_traffic_before_it() {
        let l = link(0.5, Some(Burst { p_gb: 0.1, p_bg: 0.3, loss: 0.9 }));
        let every = pattern(5, Channel::Event, &l, 500);
        let mut sparse = Losses::new(5, Channel::Event, &l);
        for k in (0..500).step_by(7) {
            assert_eq!(sparse.lost(k), every[k as usize], "step {k}");
        }
    }

    #[test]
    fn channels_and_seeds_draw_apart() {
        let l = link(0.5, None);
        let a = pattern(5, Channel::Event, &l, 200);
        assert_ne!(a, pattern(5, Channel::Control, &l, 200));
        assert_ne!(a, pattern(6, Channel::Event, &l, 200));
        assert_eq!(a, pattern(5, Channel::Event, &l, 200));
    }

    #[test]
    fn a_burst_loses_in_runs_at_the_chain_s_stationary_rate() {
        // p_gb = 0.02, p_bg = 0.2: bad a fraction 0.02 / 0.22 = 0.0909 of the steps, bursts of
        // 1 / 0.2 = 5 steps on average; everything lost in the bad state, nothing in the good.
        let l = link(0.0, Some(Burst { p_gb: 0.02, p_bg: 0.2, loss: 1.0 }));
        let lost = pattern(11, Channel::Output, &l, 200_000);
        let rate = lost.iter().filter(|&&x| x).count() as f64 / lost.len() as f64;
        assert!((rate - 0.0909).abs() < 0.01, "{rate}");
        let runs = lost.windows(2).filter(|w| w[0] && !w[1]).count() as f64;
        let mean_run = lost.iter().filter(|&&x| x).count() as f64 / runs;
        assert!((mean_run - 5.0).abs() < 0.5, "{mean_run}");
        // The same mean loss as Bernoulli, in runs: Bernoulli's mean run is 1 / (1 - 0.0909).
        let b = pattern(11, Channel::Output, &link(0.0909, None), 200_000);
        let b_runs = b.windows(2).filter(|w| w[0] && !w[1]).count() as f64;
        assert!(b.iter().filter(|&&x| x).count() as f64 / b_runs < 1.2);
    }
}
