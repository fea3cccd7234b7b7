//! Choosing the influential neighbours (docs/model.md section 3, paper eq. 18).
//!
//! `I_ij = sqrt(dv^2 + dvz^2 + (V_i (dphi_ali + dphi_att))^2)`; the k largest are kept, ties to the
//! lower id, so the choice is a function of the set of candidates, never of their order.

use crate::interaction::PairTerms;

/// Influence of one neighbour (paper eq. 18), `speed` being i's horizontal speed `V_i`.
#[inline]
pub fn influence(t: &PairTerms, speed: f64) -> f64 {
    influence_squared(t, speed).sqrt()
}

/// `I_ij^2`: ranks candidates exactly as `I_ij` does, without a square root per candidate.
#[inline]
pub fn influence_squared(t: &PairTerms, speed: f64) -> f64 {
    let turn = speed * (t.dphi_ali + t.dphi_att);
    t.dv * t.dv + t.dvz * t.dvz + turn * turn
}

/// A candidate kept by [`TopK`], ranked by `influence_sq`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Chosen {
    pub id: u32,
    pub influence_sq: f64,
    pub terms: PairTerms,
}

impl Chosen {
    /// `I_ij`.
    pub fn influence(&self) -> f64 {
        self.influence_sq.sqrt()
    }
}

/// The k most influential candidates, sorted by decreasing influence then increasing id.
/// Keeps its buffer between uses so the step loop does not allocate.
#[derive(Clone, Debug, Default)]
pub struct TopK {
    k: usize,
    kept: Vec<Chosen>,
}

impl TopK {
    pub fn new(k: usize) -> Self {
        TopK {
            k,
            kept: Vec::with_capacity(k + 1),
        }
    }

    /// Start a new selection of `k` candidates.
    pub fn reset(&mut self, k: usize) {
        self.k = k;
        self.kept.clear();
    }

    /// `a` ranks before `b`: larger influence, or equal influence and lower id.
    #[inline]
    fn before(a: &Chosen, b: &Chosen) -> bool {
        a.influence_sq > b.influence_sq || (a.influence_sq == b.influence_sq && a.id < b.id)
    }

    /// Offer a candidate. Non-finite influences are never chosen.
    #[inline]
    pub fn offer(&mut self, c: Chosen) {
        if !c.influence_sq.is_finite() || self.k == 0 {
            return;
        }
        if self.kept.len() == self.k && !Self::before(&c, &self.kept[self.k - 1]) {
            return;
        }
        self.insert(c);
    }

    /// Insert a candidate that ranks before the current k-th (or fills a free place): it goes
    /// in at the end and moves up past every kept one it ranks before; ties keep the order of
    /// arrival. No call and no shifting of the buffer: k is small.
    #[inline]
    pub(crate) fn insert(&mut self, c: Chosen) {
        if self.kept.len() == self.k {
            self.kept.pop();
        }
        self.kept.push(c);
        let mut at = self.kept.len() - 1;
        while at > 0 && Self::before(&c, &self.kept[at - 1]) {
            self.kept[at] = self.kept[at - 1];
            at -= 1;
        }
        self.kept[at] = c;
    }

    /// Append a candidate the caller has already ranked after every kept one (the fast pair
    /// path's selection, `pair_lanes.rs`, which applies [`TopK::offer`]'s rule itself).
    #[inline]
    pub(crate) fn push_ranked(&mut self, c: Chosen) {
        debug_assert!(self.kept.len() < self.k);
        debug_assert!(self.kept.last().is_none_or(|x| Self::before(x, &c)));
        self.kept.push(c);
    }

    /// The chosen, most influential first.
    pub fn chosen(&self) -> &[Chosen] {
        &self.kept
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(id: u32, influence_sq: f64) -> Chosen {
        Chosen {
            id,
            influence_sq,
            terms: PairTerms::default(),
        }
    }

    #[test]
    fn ties_go_to_the_lower_id_whatever_the_order() {
        let mut a = TopK::new(2);
        for x in [c(5, 1.0), c(2, 1.0), c(9, 0.5), c(3, 1.0)] {
            a.offer(x);
        }
        let ids: Vec<u32> = a.chosen().iter().map(|x| x.id).collect();
        assert_eq!(ids, vec![2, 3]);
    }

    #[test]
    fn nan_influence_is_never_chosen() {
        let mut a = TopK::new(2);
        a.offer(c(1, f64::NAN));
        a.offer(c(2, 0.1));
        assert_eq!(a.chosen().len(), 1);
        assert_eq!(a.chosen()[0].id, 2);
    }
}
