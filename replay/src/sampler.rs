//! Samplers: how a table picks the transitions of a sampled batch.
//!
//! Three kinds, as Reverb's selectors:
//!
//! - [`SamplerKind::Uniform`]: every held transition equally likely, with replacement.
//! - [`SamplerKind::Fifo`]: the oldest held transitions first (the k-th draw of a batch takes the
//!   k-th oldest; with `max_times_sampled = 1` the table behaves as a queue).
//! - [`SamplerKind::Prioritized`]: proportional prioritized replay (Schaul et al., 2016). A
//!   transition with priority p_i is drawn with probability P(i) = (p_i + ε)^α / Σ_k (p_k + ε)^α;
//!   the learner corrects the bias with importance weights w_i = (N·P(i))^(−β), normalised by the
//!   largest weight of the batch.
//!
//! The prioritized sampler keeps (p_i + ε)^α in a [`SumTree`] over the table's ring slots, so an
//! update and a draw each cost O(log capacity), and a batch of n is drawn stratified: the total
//! mass is cut into n equal segments and one point is drawn uniformly in each.

use maxent_core::rng::Rng;
use serde::{Deserialize, Serialize};

/// Which sampler a table uses. Serialised as `{"kind": "uniform"}`, `{"kind": "fifo"}` or
/// `{"kind": "prioritized", "alpha": 0.6, "beta": 0.4, "eps": 1e-6}`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SamplerKind {
    /// Uniform with replacement.
    #[default]
    Uniform,
    /// Oldest first.
    Fifo,
    /// Proportional prioritized replay.
    Prioritized {
        /// How strongly priorities shape the distribution (0 = uniform).
        alpha: f64,
        /// Importance-sampling exponent (1 = full correction); may be annealed at run time
        /// with `Table::set_beta`.
        beta: f64,
        /// Added to every priority so that no held transition has probability zero.
        #[serde(default = "default_eps")]
        eps: f64,
    },
}

fn default_eps() -> f64 {
    1e-6
}

impl SamplerKind {
    /// Prioritized replay with the proportional variant's settings from the PER paper:
    /// α = 0.6, β = 0.4, ε = 1e-6.
    pub fn prioritized_default() -> Self {
        SamplerKind::Prioritized {
            alpha: 0.6,
            beta: 0.4,
            eps: default_eps(),
        }
    }

    /// Checks the parameters: α, β and ε finite and non-negative.
    pub fn validate(&self) -> Result<(), maxent_core::Invalid> {
        self.validate_problems().map_err(maxent_core::Invalid)
    }

    fn validate_problems(&self) -> Result<(), String> {
        if let SamplerKind::Prioritized { alpha, beta, eps } = *self {
            for (name, v) in [("alpha", alpha), ("beta", beta), ("eps", eps)] {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(format!(
                        "prioritized sampler needs a finite, non-negative {name}, got {v}"
                    ));
                }
            }
        }
        Ok(())
    }

    /// A short name for logs and metrics.
    pub fn name(&self) -> &'static str {
        match self {
            SamplerKind::Uniform => "uniform",
            SamplerKind::Fifo => "fifo",
            SamplerKind::Prioritized { .. } => "prioritized",
        }
    }
}

/// A binary tree of f64 sums over `len` non-negative leaf values.
///
/// Stored as an array of 2·P nodes (P the smallest power of two ≥ `len`): node 1 is the root,
/// node i has children 2i and 2i + 1, leaves sit at P..P + len. Every inner node is recomputed
/// as the sum of its two children whenever a leaf below it changes, so the root is always the
/// exact floating-point sum of the leaves, with no drift from adding deltas.
#[derive(Clone, Debug)]
pub struct SumTree {
    len: usize,
    /// P, the number of leaf positions.
    width: usize,
    nodes: Vec<f64>,
    /// Reused node list for [`SumTree::set_many`].
    pending: Vec<usize>,
}

impl SumTree {
    /// A tree of `len` leaves, all zero.
    pub fn new(len: usize) -> Self {
        let width = len.max(1).next_power_of_two();
        Self {
            len,
            width,
            nodes: vec![0.0; 2 * width],
            pending: Vec::new(),
        }
    }

    /// The number of leaves.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the tree has no leaves.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The sum of every leaf.
    pub fn total(&self) -> f64 {
        self.nodes[1]
    }

    /// Leaf `i`, or 0 when `i` is out of range.
    pub fn get(&self, i: usize) -> f64 {
        if i < self.len {
            self.nodes[self.width + i]
        } else {
            0.0
        }
    }

    /// Sets leaf `i` to `value` in O(log len). Out-of-range indices are ignored; a negative or
    /// non-finite value is stored as 0.
    pub fn set(&mut self, i: usize, value: f64) {
        if i >= self.len {
            return;
        }
        let mut node = self.width + i;
        self.nodes[node] = clean(value);
        while node > 1 {
            node /= 2;
            self.nodes[node] = self.nodes[2 * node] + self.nodes[2 * node + 1];
        }
    }

    /// Sets many leaves at once, as [`SumTree::set`] each (a later update of the same leaf
    /// wins), in O(k log len) but level by level: the k ancestors of one level are recomputed
    /// before the next level's, so their memory loads overlap instead of each walk to the root
    /// waiting on its own cache misses.
    pub fn set_many(&mut self, updates: impl IntoIterator<Item = (usize, f64)>) {
        let mut pending = std::mem::take(&mut self.pending);
        pending.clear();
        for (i, value) in updates {
            if i < self.len {
                self.nodes[self.width + i] = clean(value);
                pending.push(self.width + i);
            }
        }
        if !pending.is_empty() {
            let mut level = self.width;
            while level > 1 {
                for node in pending.iter_mut() {
                    *node /= 2;
                    let p = *node;
                    self.nodes[p] = self.nodes[2 * p] + self.nodes[2 * p + 1];
                }
                level /= 2;
            }
        }
        self.pending = pending;
    }

    /// Sets leaves `start..start + count` (clipped to the tree) to `value` in
    /// O(count + log len): the changed leaves' ancestors are recomputed level by level.
    pub fn fill(&mut self, start: usize, count: usize, value: f64) {
        let end = start.saturating_add(count).min(self.len);
        if start >= end {
            return;
        }
        let value = clean(value);
        self.nodes[self.width + start..self.width + end].fill(value);
        let (mut lo, mut hi) = ((self.width + start) / 2, (self.width + end - 1) / 2);
        while lo >= 1 {
            for p in lo..=hi {
                self.nodes[p] = self.nodes[2 * p] + self.nodes[2 * p + 1];
            }
            lo /= 2;
            hi /= 2;
        }
    }

    /// The leaf where the running sum of leaves passes `u`: the i with
    /// Σ_{k<i} leaf_k ≤ u < Σ_{k≤i} leaf_k. A `u` at or past the total (rounding) gives the last
    /// positive leaf; a zero leaf is never returned. `None` when the total is zero.
    pub fn find(&self, mut u: f64) -> Option<usize> {
        if self.total() <= 0.0 {
            return None;
        }
        let mut node = 1;
        while node < self.width {
            let left = self.nodes[2 * node];
            // Go left when u falls in the left mass, or when the right subtree is empty (u
            // beyond the total through rounding); a node with positive mass has a positive
            // child, so this never walks into a zero subtree.
            if u < left || self.nodes[2 * node + 1] <= 0.0 {
                node *= 2;
            } else {
                u -= left;
                node = 2 * node + 1;
            }
        }
        Some((node - self.width).min(self.len - 1))
    }

    /// Draws `n` leaves stratified: the mass is cut into `n` equal segments and one point is
    /// drawn uniformly in each, so the draws come out in leaf order. Appends the leaf indices to
    /// `out`; returns false (appending nothing) when the total is zero.
    pub fn sample_stratified(&self, n: usize, rng: &mut Rng, out: &mut Vec<usize>) -> bool {
        let total = self.total();
        if total <= 0.0 {
            return false;
        }
        let segment = total / n as f64;
        let mut k = 0;
        while k < n {
            let lanes = LANES.min(n - k);
            let mut u = [0.0; LANES];
            for (j, u) in u[..lanes].iter_mut().enumerate() {
                *u = ((k + j) as f64 + rng.uniform()) * segment;
            }
            self.find_lanes(&mut u[..lanes], out);
            k += lanes;
        }
        true
    }

    /// [`SumTree::find`] for up to [`LANES`] points at once, descending in lockstep so that the
    /// memory loads of the different descents overlap (a descent alone waits on one cache miss
    /// per level of a large tree). The total must be positive.
    fn find_lanes(&self, u: &mut [f64], out: &mut Vec<usize>) {
        let lanes = u.len().min(LANES);
        let mut node = [1usize; LANES];
        let mut level = self.width;
        while level > 1 {
            for (nd, u) in node[..lanes].iter_mut().zip(u.iter_mut()) {
                let left = self.nodes[2 * *nd];
                let right = self.nodes[2 * *nd + 1];
                if *u < left || right <= 0.0 {
                    *nd *= 2;
                } else {
                    *u -= left;
                    *nd = 2 * *nd + 1;
                }
            }
            level /= 2;
        }
        out.extend(
            node[..lanes]
                .iter()
                .map(|&nd| (nd - self.width).min(self.len - 1)),
        );
    }
}

/// How many tree descents [`SumTree::sample_stratified`] runs in lockstep.
const LANES: usize = 16;

fn clean(v: f64) -> f64 {
    if v.is_finite() && v > 0.0 {
        v
    } else {
        0.0
    }
}

/// Normalised importance weights for a prioritized batch: with w_i = (N·P(i))^(−β) and
/// normalisation by the batch's largest weight (the one of the least likely draw), N cancels and
/// w_i / max_j w_j = (P_min / P(i))^β. Writes one weight per probability into `out` (cleared
/// first). Non-positive probabilities (never drawn) get weight 0.
pub fn importance_weights(probabilities: &[f64], beta: f64, out: &mut Vec<f32>) {
    out.clear();
    let p_min = probabilities
        .iter()
        .copied()
        .filter(|&p| p > 0.0)
        .fold(f64::INFINITY, f64::min);
    out.extend(probabilities.iter().map(|&p| {
        if p > 0.0 {
            (p_min / p).powf(beta) as f32
        } else {
            0.0
        }
    }));
}

/// The set of ring slots that can be drawn, for uniform sampling when items can be removed from
/// the middle of the ring (max times sampled): a dense array of slots plus each slot's position
/// in it, so that insertion, removal (swap with the last) and a uniform draw are all O(1).
#[derive(Clone, Debug)]
pub(crate) struct LiveSet {
    slots: Vec<u32>,
    /// Position of each slot in `slots`, or `ABSENT`.
    pos: Vec<u32>,
}

const ABSENT: u32 = u32::MAX;

impl LiveSet {
    /// An empty set over `capacity` slots; `capacity` must be below `u32::MAX`.
    pub(crate) fn new(capacity: usize) -> Self {
        Self {
            slots: Vec::with_capacity(capacity),
            pos: vec![ABSENT; capacity],
        }
    }

    pub(crate) fn len(&self) -> usize {
        self.slots.len()
    }

    pub(crate) fn insert(&mut self, slot: usize) {
        if self.pos[slot] == ABSENT {
            self.pos[slot] = self.slots.len() as u32;
            self.slots.push(slot as u32);
        }
    }

    pub(crate) fn remove(&mut self, slot: usize) {
        let p = self.pos[slot];
        if p == ABSENT {
            return;
        }
        let last = self.slots.len() - 1;
        let moved = self.slots[last];
        self.slots.swap_remove(p as usize);
        if p as usize != last {
            self.pos[moved as usize] = p;
        }
        self.pos[slot] = ABSENT;
    }

    /// A uniformly drawn member; the set must not be empty.
    pub(crate) fn draw(&self, rng: &mut Rng) -> usize {
        self.slots[rng.below(self.slots.len())] as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fill_matches_set() {
        let mut a = SumTree::new(13);
        let mut b = SumTree::new(13);
        a.fill(3, 7, 2.5);
        for i in 3..10 {
            b.set(i, 2.5);
        }
        for i in 0..13 {
            assert_eq!(a.get(i), b.get(i));
        }
        assert_eq!(a.total(), 17.5);
        assert_eq!(a.nodes, b.nodes);
        // Clipped at the end, ignored past it.
        a.fill(12, 5, 1.0);
        a.set(40, 9.0);
        assert_eq!(a.total(), 18.5);
    }

    #[test]
    fn set_many_matches_set() {
        let mut a = SumTree::new(37);
        let mut b = SumTree::new(37);
        let ups = [
            (3, 1.0),
            (36, 2.0),
            (3, 4.0),
            (0, 0.5),
            (99, 7.0),
            (17, -1.0),
        ];
        a.set_many(ups);
        for (i, v) in ups {
            b.set(i, v);
        }
        assert_eq!(a.nodes, b.nodes);
        assert_eq!(a.total(), 6.5);
        let mut one = SumTree::new(1);
        one.set_many([(0, 2.0)]);
        assert_eq!(one.total(), 2.0);
    }

    #[test]
    fn single_leaf_tree() {
        let mut t = SumTree::new(1);
        assert_eq!(t.find(0.0), None);
        t.set(0, 3.0);
        assert_eq!(t.total(), 3.0);
        assert_eq!(t.find(2.9), Some(0));
        assert_eq!(t.find(10.0), Some(0));
        t.fill(0, 1, 0.5);
        assert_eq!(t.total(), 0.5);
    }

    #[test]
    fn find_never_returns_a_zero_leaf() {
        let mut t = SumTree::new(6);
        t.set(1, 1.0);
        t.set(4, 2.0);
        assert_eq!(t.find(0.0), Some(1));
        assert_eq!(t.find(0.999), Some(1));
        assert_eq!(t.find(1.0), Some(4));
        assert_eq!(t.find(3.0), Some(4));
        assert_eq!(t.find(1e9), Some(4));
        t.set(4, f64::NAN);
        assert_eq!(t.get(4), 0.0);
        assert_eq!(t.find(5.0), Some(1));
    }

    #[test]
    fn weights_by_hand() {
        let mut w = Vec::new();
        importance_weights(&[0.1, 0.4, 0.2], 0.5, &mut w);
        assert_eq!(w[0], 1.0);
        assert!((w[1] - 0.5).abs() < 1e-6);
        assert!((w[2] - 0.5f32.sqrt()).abs() < 1e-6);
        importance_weights(&[0.1, 0.4], 0.0, &mut w);
        assert_eq!(w, vec![1.0, 1.0]);
    }

    #[test]
    fn live_set_insert_remove_draw() {
        let mut s = LiveSet::new(5);
        for i in [4, 0, 2, 2] {
            s.insert(i);
        }
        assert_eq!(s.len(), 3);
        s.remove(4);
        s.remove(4);
        assert_eq!(s.len(), 2);
        let mut rng = Rng::seed(1);
        let mut seen = [0usize; 5];
        for _ in 0..1000 {
            seen[s.draw(&mut rng)] += 1;
        }
        assert_eq!(seen[1] + seen[3] + seen[4], 0);
        assert!(seen[0] > 400 && seen[2] > 400, "{seen:?}");
        s.remove(0);
        s.remove(2);
        assert_eq!(s.len(), 0);
        s.insert(3);
        assert_eq!(s.draw(&mut rng), 3);
    }

    #[test]
    fn sampler_kind_serde_and_validation() {
        let k: SamplerKind =
            serde_json::from_str(r#"{"kind":"prioritized","alpha":0.6,"beta":0.4}"#).unwrap();
        assert_eq!(
            k,
            SamplerKind::Prioritized {
                alpha: 0.6,
                beta: 0.4,
                eps: 1e-6
            }
        );
        let s = serde_json::to_string(&SamplerKind::Fifo).unwrap();
        assert_eq!(s, r#"{"kind":"fifo"}"#);
        assert!(k.validate().is_ok());
        let bad = SamplerKind::Prioritized {
            alpha: -1.0,
            beta: 0.4,
            eps: 0.0,
        };
        assert!(bad.validate().unwrap_err().0.contains("alpha"));
    }
}
