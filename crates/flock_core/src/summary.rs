//! The run summary (docs/model.md section 7): means over the control ticks after the transient
//! `T_skip`, accumulated one tick at a time.
//!
//! The one home of the summary: the batch engine feeds it from its loop, and the sim process of a
//! distributed run feeds it through the bindings, so both give the same bits.

use serde::Serialize;

use crate::metrics;

/// Means over a run after the transient `T_skip` (docs/model.md section 7).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Summary {
    pub agents: usize,
    pub duration: f64,
    pub seed: u64,
    /// Ticks after `T_skip` over which the means are taken.
    pub samples: usize,
    pub mean_p: f64,
    pub std_p: f64,
    pub mean_d: f64,
    pub mean_dmin: f64,
    pub min_dmin: f64,
    pub chi_p: f64,
    /// Ticks with `d_min < d_col`.
    pub collisions: usize,
    pub mean_milling: f64,
    pub final_g_ali: f64,
    pub final_g_att: f64,
}

/// The per-tick sums behind a [`Summary`].
#[derive(Clone, Debug)]
pub struct SummaryAccumulator {
    agents: usize,
    t_skip: f64,
    d_col: f64,
    series_p: Vec<f64>,
    sum_d: f64,
    sum_dmin: f64,
    min_dmin: f64,
    sum_mill: f64,
    collisions: usize,
}

impl SummaryAccumulator {
    pub fn new(agents: usize, t_skip: f64, d_col: f64) -> Self {
        SummaryAccumulator {
            agents,
            t_skip,
            d_col,
            series_p: Vec::new(),
            sum_d: 0.0,
            sum_dmin: 0.0,
            min_dmin: f64::INFINITY,
            sum_mill: 0.0,
            collisions: 0,
        }
    }

    /// Room for `ticks` samples of P, so that a run of known length does not grow the series as
    /// it goes (no allocation per step).
    pub fn reserve(&mut self, ticks: usize) {
        self.series_p.reserve(ticks);
    }

    /// Whether the tick at time `now` enters the means (it is not before `T_skip`): a caller
    /// that needs the metrics for nothing else may skip computing them when it does not.
    pub fn counts(&self, now: f64) -> bool {
        now + 1e-9 >= self.t_skip
    }

    /// Account the metrics of the tick at time `now`; ticks before `T_skip` are left out.
    pub fn add(&mut self, now: f64, pol: f64, disp: f64, dmin: f64, mill: f64) {
        if !self.counts(now) {
            return;
        }
        self.series_p.push(pol);
        self.sum_d += disp;
        self.sum_dmin += dmin;
        self.min_dmin = self.min_dmin.min(dmin);
        self.sum_mill += mill;
        self.collisions += (dmin < self.d_col) as usize;
    }

    /// Ticks accounted so far.
    pub fn samples(&self) -> usize {
        self.series_p.len()
    }

    /// The summary of the ticks accounted so far.
    pub fn finish(&self, duration: f64, seed: u64, final_g_ali: f64, final_g_att: f64) -> Summary {
        let samples = self.series_p.len();
        let s = samples.max(1) as f64;
        let mean_p = self.series_p.iter().sum::<f64>() / s;
        Summary {
            agents: self.agents,
            duration,
            seed,
            samples,
            mean_p,
            std_p: (self
                .series_p
                .iter()
                .map(|x| (x - mean_p) * (x - mean_p))
                .sum::<f64>()
                / s)
                .sqrt(),
            mean_d: self.sum_d / s,
            mean_dmin: self.sum_dmin / s,
            min_dmin: self.min_dmin,
            chi_p: metrics::susceptibility(&self.series_p, self.agents),
            collisions: self.collisions,
            mean_milling: self.sum_mill / s,
            final_g_ali,
            final_g_att,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_before_the_transient_are_left_out() {
        let mut acc = SummaryAccumulator::new(10, 1.0, 0.5);
        acc.add(0.5, 0.0, 100.0, 0.1, 1.0);
        acc.add(1.0, 0.4, 2.0, 1.0, 0.0);
        acc.add(1.5, 0.6, 4.0, 0.2, 0.0);
        let s = acc.finish(2.0, 7, 0.1, 0.2);
        assert_eq!(s.samples, 2);
        assert!((s.mean_p - 0.5).abs() < 1e-15);
        assert!((s.std_p - 0.1).abs() < 1e-15);
        assert!((s.mean_d - 3.0).abs() < 1e-15);
        assert_eq!(s.min_dmin, 0.2);
        assert_eq!(s.collisions, 1);
        assert!((s.chi_p - 10.0 * 0.01).abs() < 1e-14);
        assert_eq!((s.seed, s.final_g_ali, s.final_g_att), (7, 0.1, 0.2));
    }

    #[test]
    fn no_sample_gives_nan_susceptibility_and_zero_means() {
        let s = SummaryAccumulator::new(3, 10.0, 0.5).finish(5.0, 0, 0.0, 0.0);
        assert_eq!(s.samples, 0);
        assert!(s.chi_p.is_nan());
        assert_eq!((s.mean_p, s.mean_d, s.collisions), (0.0, 0.0, 0));
        assert_eq!(s.min_dmin, f64::INFINITY);
    }
}
