//! A replay table: a named, fixed-capacity ring of transitions with FIFO eviction, sampled by a
//! uniform, FIFO or prioritized sampler ([`crate::sampler`]).
//!
//! Storage is structure-of-arrays, preallocated at creation, so inserting and sampling never
//! allocate per transition (an insert copies whole runs of rows; a sample appends rows to the
//! caller's batch, whose allocation is reused). The same table backs the in-process replay of
//! `maxent train` and the replay service, where [`crate::limiter::LimitedTable`] wraps it.
//!
//! # Keys and slots
//!
//! Every inserted transition gets a key: its global insertion index (0 for the first
//! transition ever inserted, counting evicted ones; after [`Table::set_counters`] the count goes
//! on from the restored value). The held keys form one window `[oldest, inserted)` of the ring,
//! and key k sits in ring slot `(head_slot + k − oldest) mod capacity`, so a key stays valid for as
//! long as its transition is held and [`Table::update_priorities`] can tell a stale key from a
//! held one.
//!
//! # Max times sampled
//!
//! With `max_times_sampled = Some(m)`, a transition drawn m times is removed: it can no longer be
//! drawn, updated or snapshotted, and [`Table::len`] no longer counts it. Its ring slot is not
//! compacted away: a removed transition at the oldest end frees its slot at once (the ring's
//! oldest end moves past it), but one removed from the middle keeps its slot until FIFO eviction
//! reaches it. So while there are such holes, an insert into a full ring evicts the oldest held
//! transition even though fewer than `capacity` are held. With the FIFO sampler draws take the
//! oldest first, so removals happen at the oldest end and no capacity is lost. A batch of n draws
//! is all or nothing: it fails with [`TableError::Exhausted`] (changing nothing) when the held
//! transitions have fewer than n draws left in total.
//!
//! # Snapshots
//!
//! [`Table::contents`] gives the held transitions oldest first and [`Table::inserted`] /
//! [`Table::sampled`] the counters; re-inserting the contents into a fresh table and calling
//! [`Table::set_counters`] restores the transitions, their keys and (through the counters) the
//! rate limiter's state. Per-transition priorities and draw counts are not part of a snapshot:
//! restored transitions start with the maximum priority and zero draws, unless the snapshot
//! keeps [`Table::held_priorities`] and restores them with [`Table::update_priorities`].

use crate::sampler::{importance_weights, LiveSet, SamplerKind, SumTree};
use maxent_core::batch::{Batch, BatchSpec};
use maxent_core::rng::Rng;

/// The most transitions one sample call may ask for.
pub const MAX_SAMPLE_BATCH: usize = 1 << 20;

/// Errors from creating, inserting into or sampling from a table.
#[derive(Clone, Debug, thiserror::Error, PartialEq)]
pub enum TableError {
    #[error("table {table:?} holds dims {want:?}, batch has {got:?}")]
    Dims {
        table: String,
        want: BatchSpec,
        got: BatchSpec,
    },
    #[error("invalid batch: {0}")]
    Invalid(String),
    #[error("table {table:?} holds {size} transitions, cannot sample from it")]
    Empty { table: String, size: usize },
    #[error("invalid table configuration: {0}")]
    Config(String),
    #[error(
        "table {table:?} asked for {n} transitions in one sample, more than the limit of {max}"
    )]
    BatchTooLarge { table: String, n: usize, max: u64 },
    #[error(
        "table {table:?} has {available} draws left before its transitions reach \
         max_times_sampled, a sample of {n} needs more"
    )]
    Exhausted {
        table: String,
        n: usize,
        available: u64,
    },
    #[error("table {table:?} holds only transitions of priority zero, cannot sample from it")]
    ZeroPriority { table: String },
    #[error("table {table:?} uses the {sampler} sampler; priorities apply to prioritized tables")]
    NotPrioritized {
        table: String,
        sampler: &'static str,
    },
    #[error(
        "table {table:?} uses the {sampler} sampler; a recency window (newest) needs a uniform \
         table without max_times_sampled"
    )]
    NoRecencyWindow {
        table: String,
        sampler: &'static str,
    },
    #[error("{keys} keys but {priorities} priorities; they must pair up")]
    PriorityLength { keys: usize, priorities: usize },
    #[error(
        "priority {value} for key {key} is not usable: priorities must be finite, non-negative \
         and small enough that their (p + eps)^alpha sums stay finite"
    )]
    BadPriority { key: u64, value: f64 },
}

/// What a sample drew, row by row alongside the batch: each row's key and the probability with
/// which it was drawn (1/len for uniform, 1 for FIFO, P(i) for prioritized).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SampleInfo {
    pub keys: Vec<u64>,
    pub probabilities: Vec<f64>,
}

impl SampleInfo {
    fn clear(&mut self) {
        self.keys.clear();
        self.probabilities.clear();
    }
}

/// Draw counting for tables with a max times sampled.
#[derive(Debug)]
struct DrawLimit {
    limit: u32,
    /// Draws so far, per ring slot; a slot in the held window with `times >= limit` is a hole.
    times: Vec<u32>,
    /// Σ (limit − times) over held transitions: how many more draws the table can serve.
    remaining: u64,
}

#[derive(Debug)]
struct Prioritized {
    alpha: f64,
    beta: f64,
    eps: f64,
    /// (p + ε)^α per slot; 0 for slots not held.
    tree: SumTree,
    /// The raw priority p per slot, as last set.
    priority: Vec<f64>,
    /// The largest priority ever set (initially 1): new transitions get it.
    max_priority: f64,
}

impl Prioritized {
    fn mass(&self, p: f64) -> f64 {
        (p + self.eps).powf(self.alpha)
    }
}

#[derive(Debug)]
enum Sampler {
    /// `live` is kept only with a max times sampled (removals make holes in the ring).
    Uniform {
        live: Option<LiveSet>,
    },
    Fifo,
    Prioritized(Box<Prioritized>),
}

/// A named FIFO ring of transitions with a sampler.
#[derive(Debug)]
pub struct Table {
    name: String,
    spec: BatchSpec,
    capacity: usize,
    /// `capacity` rows; the held window starts at `head_slot` and spans `inserted − head_key`
    /// ring slots (wrapping).
    data: Batch,
    /// Key of the oldest slot of the window (a held transition whenever the window is not empty).
    head_key: u64,
    head_slot: usize,
    /// Held transitions (the window minus holes).
    len: usize,
    /// Transitions inserted so far; also the key the next insert gets.
    inserted: u64,
    sampled: u64,
    sampler: Sampler,
    limit: Option<DrawLimit>,
    /// Reused slot buffer for stratified draws.
    scratch: Vec<usize>,
    /// Reused keys and probabilities for [`Table::sample_uniform`].
    info_scratch: SampleInfo,
    /// Episode returns and policy lag of what was inserted.
    insert_stats: crate::episodes::InsertStats,
    /// Exactly-once state of the producers that tag their inserts (the replay service's).
    producers: crate::producers::Producers,
}

impl Table {
    /// An empty table for transitions of `spec` holding at most `capacity` of them, sampled
    /// uniformly. Panics if `capacity` is 0 (use [`Table::with_sampler`] for a checked
    /// constructor).
    pub fn new(name: impl Into<String>, spec: BatchSpec, capacity: usize) -> Self {
        assert!(capacity > 0, "table capacity must be positive");
        Self::build(name.into(), spec, capacity, SamplerKind::Uniform, None)
    }

    /// An empty table with the given sampler and, optionally, a number of draws after which a
    /// transition is removed (see the module docs). Checks every parameter.
    pub fn with_sampler(
        name: impl Into<String>,
        spec: BatchSpec,
        capacity: usize,
        sampler: SamplerKind,
        max_times_sampled: Option<u32>,
    ) -> Result<Self, TableError> {
        let name = name.into();
        if capacity == 0 {
            return Err(TableError::Config(format!(
                "table {name:?}: capacity must be positive"
            )));
        }
        if capacity >= u32::MAX as usize {
            return Err(TableError::Config(format!(
                "table {name:?}: capacity {capacity} is too large (at most {})",
                u32::MAX - 1
            )));
        }
        if let (SamplerKind::Prioritized { eps, .. }, Some(_)) = (sampler, max_times_sampled) {
            if eps <= 0.0 {
                return Err(TableError::Config(format!(
                    "table {name:?}: a prioritized table with max_times_sampled needs eps > 0, \
                     so that every held transition can be drawn"
                )));
            }
        }
        if max_times_sampled == Some(0) {
            return Err(TableError::Config(format!(
                "table {name:?}: max_times_sampled must be at least 1 (or unset)"
            )));
        }
        sampler
            .validate()
            .map_err(|e| TableError::Config(format!("table {name:?}: {e}")))?;
        Ok(Self::build(
            name,
            spec,
            capacity,
            sampler,
            max_times_sampled,
        ))
    }

    fn build(
        name: String,
        spec: BatchSpec,
        capacity: usize,
        kind: SamplerKind,
        max_times_sampled: Option<u32>,
    ) -> Self {
        let mut data = Batch::with_capacity(spec, capacity);
        let (o, a) = (spec.obs_dim, spec.act_dim);
        data.obs.resize(capacity * o, 0.0);
        data.action.resize(capacity * a, 0.0);
        data.reward.resize(capacity, 0.0);
        data.next_obs.resize(capacity * o, 0.0);
        data.terminated.resize(capacity, false);
        data.truncated.resize(capacity, false);
        data.actor_id.resize(capacity, 0);
        data.episode_id.resize(capacity, 0);
        data.policy_version.resize(capacity, 0);
        let sampler = match kind {
            SamplerKind::Uniform => Sampler::Uniform {
                live: max_times_sampled.map(|_| LiveSet::new(capacity)),
            },
            SamplerKind::Fifo => Sampler::Fifo,
            SamplerKind::Prioritized { alpha, beta, eps } => {
                Sampler::Prioritized(Box::new(Prioritized {
                    alpha,
                    beta,
                    eps,
                    tree: SumTree::new(capacity),
                    priority: vec![0.0; capacity],
                    max_priority: 1.0,
                }))
            }
        };
        Self {
            name,
            spec,
            capacity,
            data,
            head_key: 0,
            head_slot: 0,
            len: 0,
            inserted: 0,
            sampled: 0,
            sampler,
            limit: max_times_sampled.map(|limit| DrawLimit {
                limit,
                times: vec![0; capacity],
                remaining: 0,
            }),
            scratch: Vec::new(),
            info_scratch: SampleInfo::default(),
            insert_stats: Default::default(),
            producers: Default::default(),
        }
    }

    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn spec(&self) -> BatchSpec {
        self.spec
    }
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    /// Transitions held now (removed ones excluded).
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// Transitions inserted since creation (evicted ones included); the next insert's key.
    /// Episode returns and insert-time policy lag of what was inserted (see
    /// [`crate::episodes`]).
    pub fn insert_summary(&self) -> crate::episodes::InsertSummary {
        self.insert_stats.summary()
    }

    /// What the table remembers of tagged producers (see [`crate::producers`]).
    pub fn producers(&self) -> &crate::producers::Producers {
        &self.producers
    }

    pub fn producers_mut(&mut self) -> &mut crate::producers::Producers {
        &mut self.producers
    }

    pub fn inserted(&self) -> u64 {
        self.inserted
    }
    /// Transitions sampled since creation.
    pub fn sampled(&self) -> u64 {
        self.sampled
    }

    /// The sampler, with its current β for a prioritized one.
    pub fn sampler(&self) -> SamplerKind {
        match &self.sampler {
            Sampler::Uniform { .. } => SamplerKind::Uniform,
            Sampler::Fifo => SamplerKind::Fifo,
            Sampler::Prioritized(p) => SamplerKind::Prioritized {
                alpha: p.alpha,
                beta: p.beta,
                eps: p.eps,
            },
        }
    }

    /// Draws after which a transition is removed, if any.
    pub fn max_times_sampled(&self) -> Option<u32> {
        self.limit.as_ref().map(|l| l.limit)
    }

    /// How many more transitions can be drawn before every held one reaches max times sampled
    /// (`u64::MAX` without a limit, 0 when empty).
    pub fn draws_left(&self) -> u64 {
        match &self.limit {
            Some(l) => l.remaining,
            None if self.len == 0 => 0,
            None => u64::MAX,
        }
    }

    /// The key of the oldest held transition.
    pub fn oldest_key(&self) -> Option<u64> {
        (self.len > 0).then_some(self.head_key)
    }

    /// Whether the transition with `key` is held (inserted, not evicted, not removed).
    pub fn contains(&self, key: u64) -> bool {
        self.held_slot(key).is_some()
    }

    /// The priority of a held transition of a prioritized table.
    pub fn priority(&self, key: u64) -> Option<f64> {
        match &self.sampler {
            Sampler::Prioritized(p) => self.held_slot(key).map(|s| p.priority[s]),
            _ => None,
        }
    }

    /// How often a held transition has been drawn, when the table counts draws (it does with a
    /// max times sampled).
    pub fn times_sampled(&self, key: u64) -> Option<u32> {
        let l = self.limit.as_ref()?;
        self.held_slot(key).map(|s| l.times[s])
    }

    /// Sets β of a prioritized table (for annealing it towards 1 during training).
    pub fn set_beta(&mut self, beta: f64) -> Result<(), TableError> {
        let sampler = self.sampler().name();
        match &mut self.sampler {
            Sampler::Prioritized(p) if beta.is_finite() && beta >= 0.0 => {
                p.beta = beta;
                Ok(())
            }
            Sampler::Prioritized(_) => Err(TableError::Config(format!(
                "table {:?}: beta must be finite and non-negative, got {beta}",
                self.name
            ))),
            _ => Err(TableError::NotPrioritized {
                table: self.name.clone(),
                sampler,
            }),
        }
    }

    /// Ring slots spanned by the held window (held transitions plus holes).
    fn window(&self) -> usize {
        (self.inserted - self.head_key) as usize
    }

    fn wrap(&self, slot: usize) -> usize {
        if slot >= self.capacity {
            slot - self.capacity
        } else {
            slot
        }
    }

    /// The slot of a key inside the window (unchecked).
    fn slot_of(&self, key: u64) -> usize {
        self.wrap(self.head_slot + (key - self.head_key) as usize)
    }

    /// The key of a slot inside the window.
    fn key_of(&self, slot: usize) -> u64 {
        let offset = if slot >= self.head_slot {
            slot - self.head_slot
        } else {
            slot + self.capacity - self.head_slot
        };
        self.head_key + offset as u64
    }

    /// Whether a slot inside the window holds a transition (is not a hole).
    fn is_live(&self, slot: usize) -> bool {
        match &self.limit {
            Some(l) => l.times[slot] < l.limit,
            None => true,
        }
    }

    fn held_slot(&self, key: u64) -> Option<usize> {
        if key < self.head_key || key >= self.inserted {
            return None;
        }
        let s = self.slot_of(key);
        self.is_live(s).then_some(s)
    }

    /// Checks that `batch` could be inserted: its dims and its contents.
    pub fn check_batch(&self, batch: &Batch) -> Result<(), TableError> {
        if batch.spec() != self.spec {
            return Err(TableError::Dims {
                table: self.name.clone(),
                want: self.spec,
                got: batch.spec(),
            });
        }
        batch.validate().map_err(|e| TableError::Invalid(e.0))
    }

    /// Inserts every transition of `batch`, evicting the oldest when full. All or nothing: a
    /// batch with the wrong dims or non-finite values changes nothing. A batch longer than the
    /// capacity keeps only its last `capacity` transitions (the others count as inserted and
    /// evicted).
    pub fn insert(&mut self, batch: &Batch) -> Result<(), TableError> {
        self.check_batch(batch)?;
        self.insert_checked(batch);
        Ok(())
    }

    /// [`Table::insert`] for a batch that passed [`Table::check_batch`].
    pub(crate) fn insert_checked(&mut self, batch: &Batch) {
        let n = batch.len();
        if n == 0 {
            return;
        }
        self.insert_stats.record(batch);
        let cap = self.capacity;
        let mut first = 0;
        if n > cap {
            // The first n − cap rows would be evicted by the rest of this batch: evict what is
            // held, and let their keys pass.
            self.evict_oldest(self.window());
            let skip = n - cap;
            self.inserted += skip as u64;
            self.head_key = self.inserted;
            self.head_slot = (self.head_slot + skip % cap) % cap;
            first = skip;
        }
        let count = n - first;
        let overflow = (self.window() + count).saturating_sub(cap);
        self.evict_oldest(overflow);
        self.skip_holes();
        let start = self.wrap(self.head_slot + self.window());
        let run = count.min(cap - start);
        self.write_run(batch, first, start, run);
        self.write_run(batch, first + run, 0, count - run);
        self.len += count;
        self.inserted += count as u64;
    }

    /// Copies `count` rows of `batch` from row `from` into ring slots `slot..slot + count` (no
    /// wrap) and readies them for sampling.
    fn write_run(&mut self, batch: &Batch, from: usize, slot: usize, count: usize) {
        if count == 0 {
            return;
        }
        let (o, a) = (self.spec.obs_dim, self.spec.act_dim);
        let (r, s, c) = (from, slot, count);
        let d = &mut self.data;
        d.obs[s * o..(s + c) * o].copy_from_slice(&batch.obs[r * o..(r + c) * o]);
        d.action[s * a..(s + c) * a].copy_from_slice(&batch.action[r * a..(r + c) * a]);
        d.reward[s..s + c].copy_from_slice(&batch.reward[r..r + c]);
        d.next_obs[s * o..(s + c) * o].copy_from_slice(&batch.next_obs[r * o..(r + c) * o]);
        d.terminated[s..s + c].copy_from_slice(&batch.terminated[r..r + c]);
        d.truncated[s..s + c].copy_from_slice(&batch.truncated[r..r + c]);
        d.actor_id[s..s + c].copy_from_slice(&batch.actor_id[r..r + c]);
        d.episode_id[s..s + c].copy_from_slice(&batch.episode_id[r..r + c]);
        d.policy_version[s..s + c].copy_from_slice(&batch.policy_version[r..r + c]);
        if let Some(l) = &mut self.limit {
            l.times[s..s + c].fill(0);
            l.remaining += l.limit as u64 * c as u64;
        }
        match &mut self.sampler {
            Sampler::Uniform { live: Some(live) } => {
                for slot in s..s + c {
                    live.insert(slot);
                }
            }
            Sampler::Prioritized(p) => {
                let mass = p.mass(p.max_priority);
                p.tree.fill(s, c, mass);
                p.priority[s..s + c].fill(p.max_priority);
            }
            Sampler::Uniform { live: None } | Sampler::Fifo => {}
        }
    }

    /// Drops the `count` oldest slots of the window (held transitions and holes alike). Only
    /// inserts call it, and they overwrite every slot they evict, so the slots' sampler state
    /// (mass in the sum-tree, membership of the live set, draw count) is left for that write.
    fn evict_oldest(&mut self, count: usize) {
        let count = count.min(self.window());
        if count == 0 {
            return;
        }
        match &mut self.limit {
            None => self.len -= count,
            Some(l) => {
                let mut slot = self.head_slot;
                for _ in 0..count {
                    let t = l.times[slot];
                    if t < l.limit {
                        self.len -= 1;
                        l.remaining -= (l.limit - t) as u64;
                    }
                    slot += 1;
                    if slot == self.capacity {
                        slot = 0;
                    }
                }
            }
        }
        self.head_key += count as u64;
        self.head_slot = (self.head_slot + count) % self.capacity;
    }

    /// Moves the window's oldest end past holes.
    fn skip_holes(&mut self) {
        if self.limit.is_none() {
            return;
        }
        while self.head_key < self.inserted && !self.is_live(self.head_slot) {
            self.head_key += 1;
            self.head_slot = self.wrap(self.head_slot + 1);
        }
    }

    /// Counts one draw of `slot` against max times sampled, removing it at the limit.
    fn count_draw(&mut self, slot: usize) {
        let Some(l) = &mut self.limit else {
            return;
        };
        l.times[slot] += 1;
        l.remaining -= 1;
        if l.times[slot] < l.limit {
            return;
        }
        self.len -= 1;
        match &mut self.sampler {
            Sampler::Uniform { live: Some(live) } => live.remove(slot),
            Sampler::Prioritized(p) => p.tree.set(slot, 0.0),
            _ => {}
        }
        if slot == self.head_slot {
            self.skip_holes();
        }
    }

    /// Whether a sample of `n` could be served now; the error it would fail with otherwise.
    pub fn check_sample(&self, n: usize) -> Result<(), TableError> {
        if n > MAX_SAMPLE_BATCH {
            return Err(TableError::BatchTooLarge {
                table: self.name.clone(),
                n,
                max: MAX_SAMPLE_BATCH as u64,
            });
        }
        if self.len == 0 {
            return Err(TableError::Empty {
                table: self.name.clone(),
                size: 0,
            });
        }
        if let Some(l) = &self.limit {
            if n as u64 > l.remaining {
                return Err(TableError::Exhausted {
                    table: self.name.clone(),
                    n,
                    available: l.remaining,
                });
            }
        }
        if let Sampler::Prioritized(p) = &self.sampler {
            if p.tree.total() <= 0.0 {
                return Err(TableError::ZeroPriority {
                    table: self.name.clone(),
                });
            }
        }
        Ok(())
    }

    /// Draws `n` transitions with the table's sampler into `out` (cleared first; for a
    /// prioritized table `out.weights` gets the importance weights) and returns their keys and
    /// probabilities. Fails, changing nothing, when the table is empty, has fewer than `n` draws
    /// left (max times sampled), holds only zero priorities, or `n` exceeds
    /// [`MAX_SAMPLE_BATCH`].
    pub fn sample(
        &mut self,
        n: usize,
        rng: &mut Rng,
        out: &mut Batch,
    ) -> Result<SampleInfo, TableError> {
        let mut info = SampleInfo::default();
        self.sample_into(n, rng, out, &mut info)?;
        Ok(info)
    }

    /// [`Table::sample`] into a caller-owned `info` (cleared first), so that a loop reuses its
    /// allocations.
    pub fn sample_into(
        &mut self,
        n: usize,
        rng: &mut Rng,
        out: &mut Batch,
        info: &mut SampleInfo,
    ) -> Result<(), TableError> {
        self.sample_newest_into(n, None, rng, out, info)
    }

    /// [`Table::sample_into`] from the `newest` most recently inserted transitions only
    /// (`None`: the table's sampler over all of them; more than are held: all of them):
    /// uniform with replacement over that window, each draw's probability 1/window. For a
    /// discriminator that must see what the current policy does, not the whole history.
    /// Uniform tables without max_times_sampled only (others:
    /// [`TableError::NoRecencyWindow`]).
    pub fn sample_newest_into(
        &mut self,
        n: usize,
        newest: Option<usize>,
        rng: &mut Rng,
        out: &mut Batch,
        info: &mut SampleInfo,
    ) -> Result<(), TableError> {
        if newest.is_some() && !matches!(self.sampler, Sampler::Uniform { live: None }) {
            return Err(TableError::NoRecencyWindow {
                table: self.name.clone(),
                sampler: self.sampler().name(),
            });
        }
        if newest == Some(0) {
            return Err(TableError::Invalid(
                "a recency window (newest) must hold at least 1 transition".into(),
            ));
        }
        self.check_sample(n)?;
        if out.spec() != self.spec {
            *out = Batch::with_capacity(self.spec, n);
        }
        out.clear();
        info.clear();
        info.keys.reserve(n);
        info.probabilities.reserve(n);
        // Draw the slots (and count the draws), then copy the rows column by column: the
        // gathers of one column are independent loads that overlap in the memory system.
        let mut slots = std::mem::take(&mut self.scratch);
        slots.clear();
        slots.reserve(n);
        match (&self.sampler, newest) {
            (_, Some(m)) => self.draw_newest(n, m, rng, &mut slots, info),
            (Sampler::Uniform { live: None }, None) => self.draw_uniform(n, rng, &mut slots, info),
            (Sampler::Uniform { live: Some(_) }, None) => {
                self.draw_uniform_live(n, rng, &mut slots, info)
            }
            (Sampler::Fifo, None) => self.draw_fifo(n, &mut slots, info),
            (Sampler::Prioritized(p), None) => {
                let beta = p.beta;
                self.draw_prioritized(n, rng, &mut slots, info);
                importance_weights(&info.probabilities, beta, &mut out.weights);
            }
        }
        gather(&self.data, &slots, out);
        // Every draw succeeds after `check_sample`; counted by rows to stay exact regardless.
        self.sampled += slots.len() as u64;
        self.scratch = slots;
        Ok(())
    }

    /// Uniform draws from the `newest` most recent transitions (a uniform table without a draw
    /// limit holds no holes: the window is the held transitions, oldest at `head_slot`).
    fn draw_newest(
        &self,
        n: usize,
        newest: usize,
        rng: &mut Rng,
        slots: &mut Vec<usize>,
        info: &mut SampleInfo,
    ) {
        let window = self.window();
        let m = newest.min(window);
        let start = window - m;
        for _ in 0..n {
            let slot = self.wrap(self.head_slot + start + rng.below(m));
            slots.push(slot);
            info.keys.push(self.key_of(slot));
        }
        info.probabilities.resize(n, 1.0 / m as f64);
    }

    /// Kept from the first API: draws `n` transitions with the table's sampler into `out`,
    /// without returning keys. For a table made by [`Table::new`] that is uniform with
    /// replacement (and draws the same rows for the same seed as before keys existed).
    pub fn sample_uniform(
        &mut self,
        n: usize,
        rng: &mut Rng,
        out: &mut Batch,
    ) -> Result<(), TableError> {
        let mut info = std::mem::take(&mut self.info_scratch);
        let r = self.sample_into(n, rng, out, &mut info);
        self.info_scratch = info;
        r
    }

    fn draw_uniform(&self, n: usize, rng: &mut Rng, slots: &mut Vec<usize>, info: &mut SampleInfo) {
        let window = self.window();
        let p = 1.0 / window as f64;
        let full = window == self.capacity;
        for _ in 0..n {
            let j = rng.below(window);
            let slot = if full {
                j
            } else {
                self.wrap(self.head_slot + j)
            };
            slots.push(slot);
            info.keys.push(self.key_of(slot));
        }
        info.probabilities.resize(n, p);
    }

    fn draw_uniform_live(
        &mut self,
        n: usize,
        rng: &mut Rng,
        slots: &mut Vec<usize>,
        info: &mut SampleInfo,
    ) {
        for _ in 0..n {
            let Sampler::Uniform { live: Some(live) } = &self.sampler else {
                return;
            };
            if live.len() == 0 {
                return;
            }
            let p = 1.0 / live.len() as f64;
            let slot = live.draw(rng);
            slots.push(slot);
            info.keys.push(self.key_of(slot));
            info.probabilities.push(p);
            self.count_draw(slot);
        }
    }

    fn draw_fifo(&mut self, n: usize, slots: &mut Vec<usize>, info: &mut SampleInfo) {
        if self.limit.is_none() {
            for k in 0..n {
                let key = self.head_key + (k % self.len) as u64;
                slots.push(self.slot_of(key));
                info.keys.push(key);
            }
            info.probabilities.resize(n, 1.0);
            return;
        }
        let mut key = self.head_key;
        for _ in 0..n {
            if self.len == 0 {
                return;
            }
            // The next held key at or after `key`, wrapping to the oldest.
            let slot = loop {
                if key < self.head_key || key >= self.inserted {
                    key = self.head_key;
                }
                let s = self.slot_of(key);
                if self.is_live(s) {
                    break s;
                }
                key += 1;
            };
            slots.push(slot);
            info.keys.push(key);
            info.probabilities.push(1.0);
            self.count_draw(slot);
            key += 1;
        }
    }

    fn draw_prioritized(
        &mut self,
        n: usize,
        rng: &mut Rng,
        slots: &mut Vec<usize>,
        info: &mut SampleInfo,
    ) {
        let Sampler::Prioritized(p) = &self.sampler else {
            return;
        };
        if self.limit.is_none() {
            // Stratified over a tree that does not change during the batch.
            p.tree.sample_stratified(n, rng, slots);
            let total = p.tree.total();
            for &slot in slots.iter() {
                info.keys.push(self.key_of(slot));
                info.probabilities.push(p.tree.get(slot) / total);
            }
            return;
        }
        // One draw at a time: a draw can remove its transition, changing the tree.
        for _ in 0..n {
            let Sampler::Prioritized(p) = &self.sampler else {
                return;
            };
            let total = p.tree.total();
            let Some(slot) = p.tree.find(rng.uniform() * total) else {
                break;
            };
            slots.push(slot);
            info.keys.push(self.key_of(slot));
            info.probabilities.push(p.tree.get(slot) / total);
            self.count_draw(slot);
        }
    }

    /// Sets the priorities of held transitions of a prioritized table, pairwise; keys no longer
    /// held (evicted, removed, never inserted) are skipped. Returns how many were applied. The
    /// whole call is rejected, changing nothing, if any priority is negative, NaN or infinite.
    /// Later inserts get the largest priority ever set (1 until one above 1 is set).
    pub fn update_priorities(
        &mut self,
        keys: &[u64],
        priorities: &[f64],
    ) -> Result<usize, TableError> {
        let sampler = self.sampler().name();
        let Table {
            sampler: Sampler::Prioritized(p),
            limit,
            head_key,
            head_slot,
            inserted,
            capacity,
            ..
        } = self
        else {
            return Err(TableError::NotPrioritized {
                table: self.name.clone(),
                sampler,
            });
        };
        if keys.len() != priorities.len() {
            return Err(TableError::PriorityLength {
                keys: keys.len(),
                priorities: priorities.len(),
            });
        }
        // Keep every sum of the tree finite: no leaf above f64::MAX / (2 × capacity).
        let max_mass = f64::MAX / (2.0 * *capacity as f64);
        if let Some((&key, &value)) = keys
            .iter()
            .zip(priorities)
            .find(|(_, &v)| !(v.is_finite() && v >= 0.0 && p.mass(v) <= max_mass))
        {
            return Err(TableError::BadPriority { key, value });
        }
        let mut applied = 0;
        let (alpha, eps) = (p.alpha, p.eps);
        let (priority, max_priority) = (&mut p.priority, &mut p.max_priority);
        let updates = keys.iter().zip(priorities).filter_map(|(&key, &value)| {
            if key < *head_key || key >= *inserted {
                return None;
            }
            let mut slot = *head_slot + (key - *head_key) as usize;
            if slot >= *capacity {
                slot -= *capacity;
            }
            if let Some(l) = limit {
                if l.times[slot] >= l.limit {
                    return None;
                }
            }
            priority[slot] = value;
            *max_priority = max_priority.max(value);
            applied += 1;
            Some((slot, (value + eps).powf(alpha)))
        });
        p.tree.set_many(updates);
        Ok(applied)
    }

    /// The held transitions, oldest first, as one batch (for snapshots).
    pub fn contents(&self) -> Batch {
        let (o, a) = (self.spec.obs_dim, self.spec.act_dim);
        let mut out = Batch::with_capacity(self.spec, self.len);
        for key in self.head_key..self.inserted {
            let slot = self.slot_of(key);
            if self.is_live(slot) {
                copy_row(&self.data, o, a, slot, &mut out);
            }
        }
        out
    }

    /// The priorities of the held transitions, oldest first (row for row with
    /// [`Table::contents`]), for a prioritized table. To restore them after re-inserting the
    /// contents and [`Table::set_counters`], pass keys `oldest_key()..inserted()` with these to
    /// [`Table::update_priorities`].
    pub fn held_priorities(&self) -> Option<Vec<f64>> {
        let Sampler::Prioritized(p) = &self.sampler else {
            return None;
        };
        Some(
            (self.head_key..self.inserted)
                .map(|key| self.slot_of(key))
                .filter(|&slot| self.is_live(slot))
                .map(|slot| p.priority[slot])
                .collect(),
        )
    }

    /// Restores counters after re-inserting contents from a snapshot: the held transitions are
    /// re-keyed so that the newest has key `inserted − 1` and the next insert gets `inserted`
    /// (`inserted` is raised to the number of slots held if it is smaller).
    pub fn set_counters(&mut self, inserted: u64, sampled: u64) {
        let window = self.window() as u64;
        let end = inserted.max(window);
        self.head_key = end - window;
        self.inserted = end;
        self.sampled = sampled;
    }
}

/// Appends rows `slots` of `d` to `out`, one column at a time.
fn gather(d: &Batch, slots: &[usize], out: &mut Batch) {
    let (o, a) = (d.obs_dim, d.act_dim);
    for &j in slots {
        out.obs.extend_from_slice(&d.obs[j * o..(j + 1) * o]);
    }
    for &j in slots {
        out.next_obs
            .extend_from_slice(&d.next_obs[j * o..(j + 1) * o]);
    }
    for &j in slots {
        out.action.extend_from_slice(&d.action[j * a..(j + 1) * a]);
    }
    out.reward.extend(slots.iter().map(|&j| d.reward[j]));
    out.terminated
        .extend(slots.iter().map(|&j| d.terminated[j]));
    out.truncated.extend(slots.iter().map(|&j| d.truncated[j]));
    out.actor_id.extend(slots.iter().map(|&j| d.actor_id[j]));
    out.episode_id
        .extend(slots.iter().map(|&j| d.episode_id[j]));
    out.policy_version
        .extend(slots.iter().map(|&j| d.policy_version[j]));
}

/// Appends row `j` of `d` to `out`.
#[inline]
fn copy_row(d: &Batch, o: usize, a: usize, j: usize, out: &mut Batch) {
    out.obs.extend_from_slice(&d.obs[j * o..(j + 1) * o]);
    out.action.extend_from_slice(&d.action[j * a..(j + 1) * a]);
    out.reward.push(d.reward[j]);
    out.next_obs
        .extend_from_slice(&d.next_obs[j * o..(j + 1) * o]);
    out.terminated.push(d.terminated[j]);
    out.truncated.push(d.truncated[j]);
    out.actor_id.push(d.actor_id[j]);
    out.episode_id.push(d.episode_id[j]);
    out.policy_version.push(d.policy_version[j]);
}

#[cfg(test)]
mod tests {
    use super::*;
    use maxent_core::batch::Transition;

    fn batch(from: usize, n: usize) -> Batch {
        let mut b = Batch::with_capacity(
            BatchSpec {
                obs_dim: 2,
                act_dim: 1,
            },
            n,
        );
        for i in from..from + n {
            b.push(&Transition {
                obs: vec![i as f32, 0.0],
                action: vec![1.0],
                reward: i as f32,
                next_obs: vec![i as f32 + 1.0, 0.0],
                terminated: false,
                truncated: false,
                actor_id: 0,
                episode_id: 0,
                policy_version: 0,
            });
        }
        b
    }

    #[test]
    fn evicts_oldest_first() {
        let mut t = Table::new(
            "t",
            BatchSpec {
                obs_dim: 2,
                act_dim: 1,
            },
            5,
        );
        t.insert(&batch(0, 3)).unwrap();
        t.insert(&batch(3, 4)).unwrap();
        assert_eq!(t.len(), 5);
        assert_eq!(t.inserted(), 7);
        let c = t.contents();
        assert_eq!(c.reward, vec![2.0, 3.0, 4.0, 5.0, 6.0]);
    }

    #[test]
    fn samples_only_held_rows_and_counts() {
        let mut t = Table::new(
            "t",
            BatchSpec {
                obs_dim: 2,
                act_dim: 1,
            },
            4,
        );
        t.insert(&batch(10, 6)).unwrap();
        let mut out = Batch::default();
        let mut rng = Rng::seed(0);
        t.sample_uniform(1000, &mut rng, &mut out).unwrap();
        assert_eq!(out.len(), 1000);
        assert!(out.reward.iter().all(|r| (12.0..=15.0).contains(r)));
        for r in 12..=15 {
            assert!(out.reward.contains(&(r as f32)));
        }
        assert_eq!(t.sampled(), 1000);
    }

    /// A recency window draws only the newest transitions, across the ring's wrap, each of
    /// them, with probability 1/window and their own keys; a window wider than the table is
    /// the whole table; other samplers and a window of 0 are refused.
    #[test]
    fn newest_window_draws_only_the_newest() {
        let mut t = Table::new("t", SPEC, 8);
        t.insert(&batch(0, 13)).unwrap(); // holds 5..=12, the ring wrapped
        let (mut out, mut info, mut rng) = (Batch::default(), SampleInfo::default(), Rng::seed(4));
        t.sample_newest_into(2000, Some(3), &mut rng, &mut out, &mut info)
            .unwrap();
        assert!(out.reward.iter().all(|r| (10.0..=12.0).contains(r)));
        for r in 10..=12 {
            assert!(out.reward.contains(&(r as f32)), "{r} never drawn");
        }
        // Each draw's key is its transition's (the reward is the insertion index here).
        assert!(info
            .keys
            .iter()
            .zip(&out.reward)
            .all(|(k, r)| *k as f32 == *r));
        assert!(info
            .probabilities
            .iter()
            .all(|p| (p - 1.0 / 3.0).abs() < 1e-12));
        assert_eq!(t.sampled(), 2000);
        t.sample_newest_into(500, Some(100), &mut rng, &mut out, &mut info)
            .unwrap();
        assert!(out.reward.iter().all(|r| (5.0..=12.0).contains(r)));
        assert!(out.reward.contains(&5.0) && out.reward.contains(&12.0));
        assert!(matches!(
            t.sample_newest_into(1, Some(0), &mut rng, &mut out, &mut info),
            Err(TableError::Invalid(_))
        ));
        let mut p =
            Table::with_sampler("p", SPEC, 4, SamplerKind::prioritized_default(), None).unwrap();
        p.insert(&batch(0, 2)).unwrap();
        let e = p
            .sample_newest_into(1, Some(1), &mut rng, &mut out, &mut info)
            .unwrap_err();
        assert!(matches!(e, TableError::NoRecencyWindow { .. }), "{e}");
        assert_eq!(p.sampled(), 0);
    }

    #[test]
    fn rejects_wrong_dims_and_nan_atomically() {
        let mut t = Table::new(
            "t",
            BatchSpec {
                obs_dim: 3,
                act_dim: 1,
            },
            4,
        );
        assert!(matches!(
            t.insert(&batch(0, 1)),
            Err(TableError::Dims { .. })
        ));
        let mut t = Table::new(
            "t",
            BatchSpec {
                obs_dim: 2,
                act_dim: 1,
            },
            4,
        );
        let mut b = batch(0, 2);
        b.reward[1] = f32::NAN;
        assert!(matches!(t.insert(&b), Err(TableError::Invalid(_))));
        assert_eq!(t.len(), 0);
        let mut out = Batch::default();
        assert!(t.sample_uniform(1, &mut Rng::seed(0), &mut out).is_err());
    }

    const SPEC: BatchSpec = BatchSpec {
        obs_dim: 2,
        act_dim: 1,
    };

    fn rewards(b: &Batch) -> Vec<usize> {
        b.reward.iter().map(|&r| r as usize).collect()
    }

    #[test]
    fn keys_are_insertion_indices() {
        let mut t = Table::new("t", SPEC, 4);
        t.insert(&batch(0, 6)).unwrap();
        assert_eq!(t.oldest_key(), Some(2));
        assert!(!t.contains(1) && t.contains(2) && t.contains(5) && !t.contains(6));
        let mut out = Batch::default();
        let info = t.sample(500, &mut Rng::seed(1), &mut out).unwrap();
        for (k, r) in info.keys.iter().zip(rewards(&out)) {
            assert_eq!(*k as usize, r, "reward i was inserted with key i");
        }
        assert!(info.probabilities.iter().all(|&p| p == 0.25));
        assert!(out.weights.is_empty());
    }

    #[test]
    fn batch_longer_than_capacity_keeps_its_tail() {
        for sampler in [
            SamplerKind::Uniform,
            SamplerKind::Fifo,
            SamplerKind::prioritized_default(),
        ] {
            for limit in [None, Some(2)] {
                let mut t = Table::with_sampler("t", SPEC, 3, sampler, limit).unwrap();
                t.insert(&batch(0, 2)).unwrap();
                t.insert(&batch(2, 7)).unwrap();
                assert_eq!(t.len(), 3);
                assert_eq!(t.inserted(), 9);
                assert_eq!(rewards(&t.contents()), vec![6, 7, 8]);
                let mut out = Batch::default();
                let info = t.sample(4, &mut Rng::seed(2), &mut out).unwrap();
                for (k, r) in info.keys.iter().zip(rewards(&out)) {
                    assert_eq!(*k as usize, r);
                    assert!((6..9).contains(&r));
                }
            }
        }
    }

    #[test]
    fn set_counters_rekeys_held_transitions() {
        let mut t = Table::new("t", SPEC, 10);
        t.insert(&batch(0, 3)).unwrap();
        t.set_counters(100, 7);
        assert_eq!((t.inserted(), t.sampled()), (100, 7));
        assert_eq!(t.oldest_key(), Some(97));
        t.insert(&batch(3, 1)).unwrap();
        assert!(t.contains(100) && !t.contains(96));
        // Counters below what is held are raised to it.
        t.set_counters(2, 0);
        assert_eq!(t.inserted(), 4);
        assert_eq!(t.oldest_key(), Some(0));
        assert_eq!(rewards(&t.contents()), vec![0, 1, 2, 3]);
    }

    #[test]
    fn update_priorities_skips_stale_keys_and_rejects_bad_values() {
        let mut t =
            Table::with_sampler("t", SPEC, 4, SamplerKind::prioritized_default(), None).unwrap();
        t.insert(&batch(0, 6)).unwrap();
        assert_eq!(t.priority(3), Some(1.0));
        assert_eq!(
            t.update_priorities(&[0, 3, 5, 99], &[5.0, 2.0, 0.5, 1.0]),
            Ok(2)
        );
        assert_eq!(t.priority(3), Some(2.0));
        assert_eq!(t.priority(5), Some(0.5));
        for bad in [f64::NAN, -1.0, f64::INFINITY] {
            assert!(matches!(
                t.update_priorities(&[2, 3], &[7.0, bad]),
                Err(TableError::BadPriority { key: 3, .. })
            ));
        }
        assert_eq!(t.priority(2), Some(1.0), "a rejected call changes nothing");
        assert!(matches!(
            t.update_priorities(&[2], &[1.0, 2.0]),
            Err(TableError::PriorityLength { .. })
        ));
        assert_eq!(t.held_priorities(), Some(vec![1.0, 2.0, 1.0, 0.5]));
        // Restoring: contents, counters, then priorities by key.
        let mut r =
            Table::with_sampler("r", SPEC, 4, SamplerKind::prioritized_default(), None).unwrap();
        r.insert(&t.contents()).unwrap();
        r.set_counters(t.inserted(), t.sampled());
        let keys: Vec<u64> = (r.oldest_key().unwrap()..r.inserted()).collect();
        let prios = t.held_priorities().unwrap();
        assert_eq!(r.update_priorities(&keys, &prios), Ok(4));
        assert_eq!(r.held_priorities(), t.held_priorities());
        assert_eq!(r.priority(3), Some(2.0));
        // New inserts get the largest priority set so far.
        t.insert(&batch(6, 1)).unwrap();
        assert_eq!(t.priority(6), Some(2.0));
        // A priority whose mass would overflow the tree's sums is refused too.
        let steep = SamplerKind::Prioritized {
            alpha: 2.0,
            beta: 1.0,
            eps: 0.0,
        };
        let mut s = Table::with_sampler("s", SPEC, 4, steep, None).unwrap();
        s.insert(&batch(0, 1)).unwrap();
        assert!(matches!(
            s.update_priorities(&[0], &[1e200]),
            Err(TableError::BadPriority { .. })
        ));
        assert_eq!(s.update_priorities(&[0], &[1e100]), Ok(1));
        let mut u = Table::new("u", SPEC, 4);
        assert_eq!(u.held_priorities(), None);
        assert!(matches!(
            u.update_priorities(&[0], &[1.0]),
            Err(TableError::NotPrioritized { .. })
        ));
        assert!(u.set_beta(1.0).is_err());
        assert!(t.set_beta(1.0).is_ok());
        assert!(t.set_beta(f64::NAN).is_err());
    }

    #[test]
    fn zero_priorities_cannot_be_sampled_until_an_insert() {
        let kind = SamplerKind::Prioritized {
            alpha: 1.0,
            beta: 1.0,
            eps: 0.0,
        };
        let mut t = Table::with_sampler("t", SPEC, 4, kind, None).unwrap();
        t.insert(&batch(0, 2)).unwrap();
        t.update_priorities(&[0, 1], &[0.0, 0.0]).unwrap();
        let mut out = Batch::default();
        assert!(matches!(
            t.sample(1, &mut Rng::seed(0), &mut out),
            Err(TableError::ZeroPriority { .. })
        ));
        t.insert(&batch(2, 1)).unwrap();
        let info = t.sample(10, &mut Rng::seed(0), &mut out).unwrap();
        assert!(info.keys.iter().all(|&k| k == 2));
        // eps = 0 with max times sampled could strand transitions: refused.
        assert!(Table::with_sampler("t", SPEC, 4, kind, Some(1)).is_err());
    }

    #[test]
    fn holes_in_the_middle_and_eviction() {
        // Uniform, each transition sampled at most once.
        let mut t = Table::with_sampler("t", SPEC, 4, SamplerKind::Uniform, Some(1)).unwrap();
        t.insert(&batch(0, 4)).unwrap();
        assert_eq!(t.draws_left(), 4);
        let mut out = Batch::default();
        let mut rng = Rng::seed(3);
        let info = t.sample(2, &mut rng, &mut out).unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t.draws_left(), 2);
        let mut held: Vec<u64> = (0..4).filter(|k| !info.keys.contains(k)).collect();
        assert_eq!(
            rewards(&t.contents()),
            held.iter().map(|&k| k as usize).collect::<Vec<_>>()
        );
        for &k in &info.keys {
            assert!(!t.contains(k) && t.times_sampled(k).is_none());
        }
        // The ring is full (holes included): one insert evicts the oldest slot.
        t.insert(&batch(4, 1)).unwrap();
        held.retain(|&k| k != 0);
        held.push(4);
        let mut want: Vec<usize> = held.iter().map(|&k| k as usize).collect();
        want.sort();
        assert_eq!(rewards(&t.contents()), want);
        assert_eq!(t.len(), want.len());
        // Sampling everything left removes everything; then nothing is left to draw.
        let n = t.len();
        let info = t.sample(n, &mut rng, &mut out).unwrap();
        let mut got = info.keys.clone();
        got.sort();
        assert_eq!(got, held);
        assert!(t.is_empty());
        assert!(matches!(
            t.sample(1, &mut rng, &mut out),
            Err(TableError::Empty { .. })
        ));
        t.insert(&batch(10, 3)).unwrap();
        assert!(matches!(
            t.sample(4, &mut rng, &mut out),
            Err(TableError::Exhausted { available: 3, .. })
        ));
        assert_eq!(t.len(), 3, "a refused sample changes nothing");
    }

    #[test]
    fn fifo_without_limit_repeats_the_oldest() {
        let mut t = Table::with_sampler("t", SPEC, 5, SamplerKind::Fifo, None).unwrap();
        t.insert(&batch(0, 7)).unwrap();
        let mut out = Batch::default();
        let info = t.sample(7, &mut Rng::seed(0), &mut out).unwrap();
        assert_eq!(info.keys, vec![2, 3, 4, 5, 6, 2, 3]);
        assert_eq!(rewards(&out), vec![2, 3, 4, 5, 6, 2, 3]);
        let info = t.sample(2, &mut Rng::seed(0), &mut out).unwrap();
        assert_eq!(info.keys, vec![2, 3]);
    }

    #[test]
    fn checked_constructor_rejects_bad_parameters() {
        let bad = [
            Table::with_sampler("t", SPEC, 0, SamplerKind::Uniform, None),
            Table::with_sampler("t", SPEC, 4, SamplerKind::Uniform, Some(0)),
            Table::with_sampler(
                "t",
                SPEC,
                4,
                SamplerKind::Prioritized {
                    alpha: f64::NAN,
                    beta: 0.4,
                    eps: 0.1,
                },
                None,
            ),
        ];
        for b in bad {
            assert!(matches!(b, Err(TableError::Config(_))));
        }
        let mut t = Table::new("t", SPEC, 4);
        t.insert(&batch(0, 1)).unwrap();
        assert!(matches!(
            t.sample(
                MAX_SAMPLE_BATCH + 1,
                &mut Rng::seed(0),
                &mut Batch::default()
            ),
            Err(TableError::BatchTooLarge { .. })
        ));
    }
}
