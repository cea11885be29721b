//! Fused elementwise kernels for the update step: a layer's bias-and-activation epilogue, the
//! activation backward (ReLU, tanh), Adam's moment and parameter updates, and Polyak averaging.
//!
//! On the CPU each is one pass over contiguous f32 memory, in place where the result replaces
//! its input. On other devices, and for other dtypes (the tabular IRL runs its MLP in f64), the
//! same arithmetic runs as ordinary candle tensor ops.
//!
//! The binary is built for the baseline x86-64 target (SSE2, 4 lanes), so each CPU kernel is
//! compiled a second time for AVX2 and picked at run time (`dispatched!`). In a profile of
//! `maxent bench sac --one-thread` on the 2-vCPU AMD EPYC (AVX2, no AVX-512) that cut these
//! kernels' time per update from ~470 to ~330 µs (Adam 184 → 98, bias and activation
//! 134 → 98, ReLU backward 116 → 98, Polyak 36 → 33; perf samples).

use super::adam::{adam_param, first_moment, second_moment, AdamStep};
use super::Activation;
use candle_core::{
    bail, CpuStorage, DType, Device, InplaceOp1, InplaceOp2, Layout, Result, Storage, Tensor,
};
use std::cell::RefCell;

fn f32_slice<'a>(s: &'a CpuStorage, l: &Layout) -> Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        (CpuStorage::F32(_), None) => bail!("fused op needs a contiguous tensor"),
        _ => bail!("fused op needs f32"),
    }
}

fn f32_slice_mut<'a>(s: &'a mut CpuStorage, l: &Layout) -> Result<&'a mut [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&mut v[a..b]),
        (CpuStorage::F32(_), None) => bail!("fused op needs a contiguous tensor"),
        _ => bail!("fused op needs f32"),
    }
}

/// Whether the CPU has AVX2 and FMA (checked once, then cached by the standard library).
#[cfg(target_arch = "x86_64")]
fn avx2_fma() -> bool {
    #[cfg(test)]
    if tests::BASELINE_ONLY.with(|b| b.get()) {
        return false;
    }
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

/// Defines an elementwise kernel compiled twice, for the baseline target and for AVX2 with FMA,
/// and picks one at run time, so one binary runs 8-wide loops where the CPU has them and still
/// runs everywhere (gemm dispatches its matmul kernels the same way). The body is the same
/// code in both: Rust does not fuse `a * b + c` into an FMA on its own, so both give the same
/// bits.
macro_rules! dispatched {
    ($(#[$doc:meta])* fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $body:block) => {
        $(#[$doc])*
        fn $name($($arg: $ty),*) {
            #[inline(always)]
            fn kernel($($arg: $ty),*) $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,fma")]
                unsafe fn wide($($arg: $ty),*) {
                    kernel($($arg),*)
                }
                if avx2_fma() {
                    // SAFETY: the CPU has AVX2 and FMA, checked just above.
                    return unsafe { wide($($arg),*) };
                }
            }
            kernel($($arg),*)
        }
    };
}

/// `a · b` for 2-D tensors. On the CPU in f32 it calls gemm directly on the operands' strides
/// (a transposed view costs no copy) and writes into fresh, unfilled memory: candle's matmul
/// zero-fills its output first, a pass over every output element that the gemm then
/// overwrites (3% of a SAC update). Otherwise it is candle's matmul.
pub fn matmul(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let direct = a.device().is_cpu()
        && b.device().is_cpu()
        && a.dtype() == DType::F32
        && b.dtype() == DType::F32
        && a.rank() == 2
        && b.rank() == 2;
    if !direct {
        return a.matmul(b);
    }
    let ((m, k), (k2, n)) = (a.dims2()?, b.dims2()?);
    if k != k2 {
        bail!("matmul: ({m}, {k}) · ({k2}, {n})");
    }
    if k == 0 || m == 0 || n == 0 {
        return Tensor::zeros((m, n), DType::F32, &Device::Cpu);
    }
    let (sa, la) = a.storage_and_layout();
    let (sb, lb) = b.storage_and_layout();
    let (Storage::Cpu(CpuStorage::F32(va)), Storage::Cpu(CpuStorage::F32(vb))) = (&*sa, &*sb)
    else {
        bail!("matmul: f32 CPU storage expected");
    };
    let (ra, ca) = (la.stride()[0], la.stride()[1]);
    let (rb, cb) = (lb.stride()[0], lb.stride()[1]);
    // The last element each operand's strides reach must lie inside its storage.
    let reach = |start: usize, rows: usize, cols: usize, rs: usize, cs: usize| {
        start + (rows - 1) * rs + (cols - 1) * cs
    };
    if reach(la.start_offset(), m, k, ra, ca) >= va.len()
        || reach(lb.start_offset(), k, n, rb, cb) >= vb.len()
    {
        bail!("matmul: a layout that reaches past its storage");
    }
    let threads = candle_core::utils::get_num_threads();
    let parallelism = if threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    let mut dst: Vec<f32> = Vec::with_capacity(m * n);
    // SAFETY: both operands lie inside their storage (checked above, strides non-negative as
    // candle's layouts are), `dst` has room for m·n elements in row-major order, and with
    // `read_dst = false` and k > 0 gemm writes every one of them (dst = 1·a·b) without reading
    // it, so `set_len` afterwards exposes only written memory.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            false,
            va.as_ptr().add(la.start_offset()),
            ca as isize,
            ra as isize,
            vb.as_ptr().add(lb.start_offset()),
            cb as isize,
            rb as isize,
            0.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
        dst.set_len(m * n);
    }
    drop((sa, sb));
    Tensor::from_vec(dst, (m, n), &Device::Cpu)
}

struct BiasAct {
    act: Option<Activation>,
}

/// `x ← f(x + b)` on every row of `x` (rows of `b.len()`), `f` inlined so the loop vectorizes.
#[inline(always)]
fn rows_plus_bias(x: &mut [f32], b: &[f32], f: impl Fn(f32) -> f32) {
    if b.is_empty() {
        return; // rows of width 0
    }
    for row in x.chunks_exact_mut(b.len()) {
        for (v, b) in row.iter_mut().zip(b) {
            *v = f(*v + b);
        }
    }
}

dispatched! {
    /// `x ← act(x + b)` row by row.
    fn bias_act_rows(x: &mut [f32], b: &[f32], act: Option<Activation>) {
        match act {
            None => rows_plus_bias(x, b, |v| v),
            Some(Activation::Relu) => rows_plus_bias(x, b, |v| v.max(0.0)),
            Some(Activation::Tanh) => rows_plus_bias(x, b, f32::tanh),
        }
    }
}

impl InplaceOp2 for BiasAct {
    fn name(&self) -> &'static str {
        "bias-act"
    }
    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<()> {
        let (_, n) = l1.shape().dims2()?;
        let b = f32_slice(s2, l2)?;
        if b.len() != n {
            bail!("bias-act: bias of {} for rows of {n}", b.len());
        }
        bias_act_rows(f32_slice_mut(s1, l1)?, b, self.act);
        Ok(())
    }
}

/// `x + b` on every row, then the activation `act` (none for an output layer): a layer's
/// epilogue in one pass. On the CPU in f32 it overwrites `x`'s storage and returns `x`, so pass
/// a tensor nothing else holds (a matmul's fresh output); otherwise it returns a new tensor.
pub fn bias_act(x: Tensor, b: &Tensor, act: Option<Activation>) -> Result<Tensor> {
    if fused(&x, b) && x.rank() == 2 {
        x.inplace_op2(b, &BiasAct { act })?;
        Ok(x)
    } else {
        let y = x.broadcast_add(b)?;
        match act {
            None => Ok(y),
            Some(Activation::Relu) => y.relu(),
            Some(Activation::Tanh) => y.tanh(),
        }
    }
}

/// `da ← da ⊙ act′`, from the activation's output `a`.
struct ActBackward {
    act: Activation,
}

impl InplaceOp2 for ActBackward {
    fn name(&self) -> &'static str {
        "activation-backward"
    }
    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<()> {
        let a = f32_slice(s2, l2)?;
        let da = f32_slice_mut(s1, l1)?;
        if da.len() != a.len() {
            bail!("activation-backward: {} vs {} elements", da.len(), a.len());
        }
        act_backward(da, a, self.act);
        Ok(())
    }
}

/// `da ← da ⊙ act′`, from the activation's output `a` (of `da`'s length).
fn act_backward(da: &mut [f32], a: &[f32], act: Activation) {
    match act {
        Activation::Relu => relu_backward(da, a),
        Activation::Tanh => tanh_backward(da, a),
    }
}

dispatched! {
    /// `g ← g·(1 − y²)`.
    fn tanh_backward(da: &mut [f32], a: &[f32]) {
        for (g, &y) in da.iter_mut().zip(a) {
            *g *= 1.0 - y * y;
        }
    }
}

/// `g ← g` where `x > 0`, else +0.
#[inline(always)]
fn relu_backward_scalar(da: &mut [f32], a: &[f32]) {
    for (g, &x) in da.iter_mut().zip(a) {
        *g = if x > 0.0 { *g } else { 0.0 };
    }
}

/// [`relu_backward_scalar`], with AVX2 written out where the CPU has it: compiled for AVX2
/// from the scalar loop, LLVM turns it into a masked store of the zeros (`vmaskmovps`), which
/// AMD's cores run slowly (the loop took 3× its baseline time in a profile on the dev
/// machine); a compare and an and, then a plain store, give the same bits.
fn relu_backward(da: &mut [f32], a: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2")]
        unsafe fn wide(da: &mut [f32], a: &[f32]) {
            use std::arch::x86_64::{
                _mm256_and_ps, _mm256_cmp_ps, _mm256_loadu_ps, _mm256_setzero_ps, _mm256_storeu_ps,
                _CMP_GT_OQ,
            };
            let n = da.len().min(a.len());
            let zero = _mm256_setzero_ps();
            let mut i = 0;
            while i + 8 <= n {
                // SAFETY: i + 8 <= n, so both 8-lane accesses lie inside their slices.
                unsafe {
                    let g = _mm256_loadu_ps(da.as_ptr().add(i));
                    let keep =
                        _mm256_cmp_ps::<_CMP_GT_OQ>(_mm256_loadu_ps(a.as_ptr().add(i)), zero);
                    _mm256_storeu_ps(da.as_mut_ptr().add(i), _mm256_and_ps(g, keep));
                }
                i += 8;
            }
            relu_backward_scalar(&mut da[i..n], &a[i..n]);
        }
        if avx2_fma() {
            // SAFETY: the CPU has AVX2, checked just above.
            return unsafe { wide(da, a) };
        }
    }
    relu_backward_scalar(da, a)
}

/// The gradient through the activation `act` whose output was `a`: `da ⊙ [a > 0]` for a ReLU,
/// `da ⊙ (1 − a²)` for a tanh. On the CPU in f32 it overwrites `da`'s storage and returns
/// `da` (pass a tensor nothing else holds); otherwise it returns a new tensor.
pub fn activation_backward(da: Tensor, a: &Tensor, act: Activation) -> Result<Tensor> {
    if fused(&da, a) && da.shape() == a.shape() {
        da.inplace_op2(a, &ActBackward { act })?;
        return Ok(da);
    }
    match act {
        Activation::Relu => &da * a.gt(&a.zeros_like()?)?.to_dtype(da.dtype())?,
        Activation::Tanh => &da * a.sqr()?.affine(-1.0, 1.0)?,
    }
}

/// Whether the fused CPU kernels apply: f32 on the CPU, contiguous.
fn fused(x: &Tensor, y: &Tensor) -> bool {
    x.device().is_cpu()
        && x.dtype() == DType::F32
        && y.dtype() == DType::F32
        && x.is_contiguous()
        && y.is_contiguous()
}

/// One whole Adam step of a parameter in one pass over its elements: both moments from `g`,
/// then the parameter from them. Three tensors change, and a custom op writes only one, so
/// the op on `m` opens `v` and the op on `v` opens `p` (three distinct storages, each locked
/// once, in that order), and the innermost loop sees all four as slices.
struct AdamFusedM<'t> {
    v: &'t Tensor,
    p: &'t Tensor,
    g: &'t Tensor,
    rule: AdamRule,
}

struct AdamFusedV<'t, 's> {
    m: RefCell<&'s mut [f32]>,
    p: &'t Tensor,
    g: &'t Tensor,
    rule: AdamRule,
}

struct AdamFusedP<'s> {
    m: RefCell<&'s mut [f32]>,
    v: RefCell<&'s mut [f32]>,
    rule: AdamRule,
}

#[derive(Clone, Copy)]
struct AdamRule {
    beta1: f32,
    beta2: f32,
    step: AdamStep<f32>,
}

impl InplaceOp1 for AdamFusedM<'_> {
    fn name(&self) -> &'static str {
        "adam-fused"
    }
    fn cpu_fwd(&self, s: &mut CpuStorage, l: &Layout) -> Result<()> {
        let m = f32_slice_mut(s, l)?;
        self.v.inplace_op1(&AdamFusedV {
            m: RefCell::new(m),
            p: self.p,
            g: self.g,
            rule: self.rule,
        })
    }
}

impl InplaceOp1 for AdamFusedV<'_, '_> {
    fn name(&self) -> &'static str {
        "adam-fused"
    }
    fn cpu_fwd(&self, s: &mut CpuStorage, l: &Layout) -> Result<()> {
        let v = f32_slice_mut(s, l)?;
        let mut m = self.m.borrow_mut();
        self.p.inplace_op2(
            self.g,
            &AdamFusedP {
                m: RefCell::new(&mut m),
                v: RefCell::new(v),
                rule: self.rule,
            },
        )
    }
}

impl InplaceOp2 for AdamFusedP<'_> {
    fn name(&self) -> &'static str {
        "adam-fused"
    }
    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<()> {
        let p = f32_slice_mut(s1, l1)?;
        let g = f32_slice(s2, l2)?;
        let (mut m, mut v) = (self.m.borrow_mut(), self.v.borrow_mut());
        let n = p.len();
        if g.len() != n || m.len() != n || v.len() != n {
            bail!("adam-fused: mismatched lengths");
        }
        adam_elementwise(p, g, &mut m, &mut v, self.rule);
        Ok(())
    }
}

dispatched! {
    /// Adam's moments and parameter step, element by element (slices of one length).
    fn adam_elementwise(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], r: AdamRule) {
        let (b1, c1, b2, c2) = (r.beta1, 1.0 - r.beta1, r.beta2, 1.0 - r.beta2);
        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            *m = first_moment(*m, g, b1, c1);
            *v = second_moment(*v, g, b2, c2);
            *p = adam_param(*p, *m, *v, &r.step);
        }
    }
}

/// One Adam step, `m`, `v` and then `p` updated from `g`: fused into one pass on the CPU in
/// f32 when all four are contiguous and distinct, else as candle tensor ops (f64, other
/// devices), which replace the tensors.
pub(crate) fn adam_step(
    p: &mut Tensor,
    m: &mut Tensor,
    v: &mut Tensor,
    g: &Tensor,
    (b1, b2): (f64, f64),
    step: AdamStep<f64>,
) -> Result<()> {
    if distinct_storages([&*p, &*m, &*v, g]) && fused(p, g) && fused(m, g) && fused(v, g) {
        return m.inplace_op1(&AdamFusedM {
            v,
            p,
            g,
            rule: AdamRule {
                beta1: b1 as f32,
                beta2: b2 as f32,
                step: step.to_f32(),
            },
        });
    }
    *m = ((&*m * b1)? + (g * (1.0 - b1))?)?;
    *v = ((&*v * b2)? + (g.sqr()? * (1.0 - b2))?)?;
    let denom = ((v.sqrt()? * step.inv_sqrt_bc2)? + step.eps)?;
    *p = ((&*p * step.decay)? - ((&*m / denom)? * step.step)?)?;
    Ok(())
}

/// Whether no two of `ts` share a storage (the nested locks of the fused step need that).
/// Runs for every parameter of every update, so it allocates nothing.
fn distinct_storages<const N: usize>(ts: [&Tensor; N]) -> bool {
    let keys: [*const Storage; N] = ts.map(|t| std::ptr::from_ref(&*t.storage_and_layout().0));
    (0..N).all(|i| keys[i + 1..].iter().all(|b| keys[i] != *b))
}

struct Polyak {
    tau: f32,
}

impl InplaceOp2 for Polyak {
    fn name(&self) -> &'static str {
        "polyak"
    }
    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<()> {
        let src = f32_slice(s2, l2)?;
        let dst = f32_slice_mut(s1, l1)?;
        if dst.len() != src.len() {
            bail!("polyak: {} vs {} elements", dst.len(), src.len());
        }
        polyak_elementwise(dst, src, self.tau);
        Ok(())
    }
}

dispatched! {
    /// `dst ← (1 − τ)·dst + τ·src`.
    fn polyak_elementwise(dst: &mut [f32], src: &[f32], tau: f32) {
        let (keep, take) = (1.0 - tau, tau);
        for (t, &s) in dst.iter_mut().zip(src) {
            *t = keep * *t + take * s;
        }
    }
}

/// `target ← (1 − τ)·target + τ·source` for each pair of parameter tensors.
pub fn polyak_update(targets: Vec<&mut Tensor>, sources: Vec<&Tensor>, tau: f32) -> Result<()> {
    if targets.len() != sources.len() {
        bail!(
            "polyak: {} targets for {} sources",
            targets.len(),
            sources.len()
        );
    }
    for (t, s) in targets.into_iter().zip(sources) {
        if fused(t, s) {
            t.inplace_op2(s, &Polyak { tau })?;
        } else {
            *t = ((&*t * (1.0 - tau) as f64)? + (s * tau as f64)?)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use std::cell::Cell;

    thread_local! {
        /// Makes this thread's kernels take the baseline path whatever the CPU has.
        pub(super) static BASELINE_ONLY: Cell<bool> = const { Cell::new(false) };
    }

    /// `f` run on the baseline path, then on the path the CPU picks.
    fn both_paths<T>(f: impl Fn() -> T) -> (T, T) {
        BASELINE_ONLY.with(|b| b.set(true));
        let base = f();
        BASELINE_ONLY.with(|b| b.set(false));
        (base, f())
    }

    /// Values of every kind the kernels meet: both signs, zeros of both signs, tiny and huge
    /// magnitudes, infinities and NaN, at lengths around the 8-lane width.
    fn awkward(n: usize, seed: u32) -> Vec<f32> {
        let special = [
            0.0,
            -0.0,
            1e-38,
            -1e-38,
            3e38,
            -3e38,
            f32::INFINITY,
            f32::NAN,
        ];
        (0..n)
            .map(|i| {
                let k = (i as u32).wrapping_mul(2_654_435_761).wrapping_add(seed);
                if k.is_multiple_of(11) {
                    special[(k / 11) as usize % special.len()]
                } else {
                    ((k % 10_007) as f32 / 5003.0 - 1.0) * 3.0
                }
            })
            .collect()
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn wide_kernels_give_the_baseline_bits() {
        for n in [0usize, 1, 7, 8, 9, 31, 64, 257] {
            let (x, y, z, w) = (awkward(n, 1), awkward(n, 2), awkward(n, 3), awkward(n, 4));
            for act in [Activation::Relu, Activation::Tanh] {
                let (a, b) = both_paths(|| {
                    let mut d = x.clone();
                    act_backward(&mut d, &y, act);
                    bits(&d)
                });
                assert_eq!(a, b, "{act:?} backward, n = {n}");
            }
            for width in [1usize, 3, 8] {
                if n % width != 0 {
                    continue;
                }
                for act in [None, Some(Activation::Relu), Some(Activation::Tanh)] {
                    let (a, b) = both_paths(|| {
                        let mut d = x.clone();
                        bias_act_rows(&mut d, &y[..width.min(n)], act);
                        bits(&d)
                    });
                    assert_eq!(a, b, "bias {act:?}, n = {n}, width {width}");
                }
            }
            let (a, b) = both_paths(|| {
                let mut d = x.clone();
                polyak_elementwise(&mut d, &y, 0.005);
                bits(&d)
            });
            assert_eq!(a, b, "polyak, n = {n}");
            let rule = AdamRule {
                beta1: 0.9,
                beta2: 0.999,
                step: AdamStep {
                    step: 3e-4,
                    inv_sqrt_bc2: 1.3,
                    eps: 1e-8,
                    decay: 0.9999,
                },
            };
            let (a, b) = both_paths(|| {
                let (mut p, mut m, mut v) = (
                    x.clone(),
                    z.clone(),
                    w.iter().map(|v| v.abs()).collect::<Vec<_>>(),
                );
                adam_elementwise(&mut p, &y, &mut m, &mut v, rule);
                (bits(&p), bits(&m), bits(&v))
            });
            assert_eq!(a, b, "adam, n = {n}");
        }
    }

    #[test]
    fn relu_backward_masks_non_positive_inputs() {
        let d = Device::Cpu;
        let da = Tensor::new(&[[1f32, 2.0, 3.0]], &d).unwrap();
        let a = Tensor::new(&[[0.5f32, 0.0, -1.0]], &d).unwrap();
        let out = activation_backward(da.copy().unwrap(), &a, Activation::Relu).unwrap();
        assert_eq!(out.to_vec2::<f32>().unwrap(), vec![vec![1.0, 0.0, 0.0]]);
        // The tensor-op path (f64) agrees.
        let f64 = |t: &Tensor| t.to_dtype(DType::F64).unwrap();
        let out = activation_backward(f64(&da), &f64(&a), Activation::Relu).unwrap();
        assert_eq!(out.to_vec2::<f64>().unwrap(), vec![vec![1.0, 0.0, 0.0]]);
    }

    #[test]
    fn tanh_backward_scales_by_one_minus_the_square() {
        let d = Device::Cpu;
        let da = Tensor::new(&[[1f32, 2.0, 3.0]], &d).unwrap();
        let a = Tensor::new(&[[0.5f32, 0.0, -1.0]], &d).unwrap();
        let out = activation_backward(da.copy().unwrap(), &a, Activation::Tanh).unwrap();
        assert_eq!(out.to_vec2::<f32>().unwrap(), vec![vec![0.75, 2.0, 0.0]]);
        let f64 = |t: &Tensor| t.to_dtype(DType::F64).unwrap();
        let out = activation_backward(f64(&da), &f64(&a), Activation::Tanh).unwrap();
        assert_eq!(out.to_vec2::<f64>().unwrap(), vec![vec![0.75, 2.0, 0.0]]);
    }

    /// The direct gemm equals candle's matmul on contiguous operands, transposed views, a view
    /// that starts inside its storage, f64 (candle's path) and an empty inner dimension.
    #[test]
    fn matmul_matches_candle_on_every_layout() {
        let d = Device::Cpu;
        let t = |r: usize, c: usize, seed: f32| {
            let v: Vec<f32> = (0..r * c)
                .map(|i| ((i as f32 + seed) * 0.37).sin())
                .collect();
            Tensor::from_vec(v, (r, c), &d).unwrap()
        };
        let close = |got: &Tensor, want: &Tensor| {
            let (g, w) = (
                got.to_vec2::<f32>().unwrap(),
                want.to_vec2::<f32>().unwrap(),
            );
            assert_eq!((g.len(), g[0].len()), (w.len(), w[0].len()));
            for (x, y) in g.iter().flatten().zip(w.iter().flatten()) {
                assert!((x - y).abs() <= 1e-5 * (1.0 + y.abs()), "{x} vs {y}");
            }
        };
        let (a, b) = (t(37, 19, 0.0), t(19, 23, 1.0));
        close(&matmul(&a, &b).unwrap(), &a.matmul(&b).unwrap());
        let (at, bt) = (t(19, 37, 2.0), t(23, 19, 3.0));
        let (at, bt) = (at.t().unwrap(), bt.t().unwrap());
        assert!(!at.is_contiguous() && !bt.is_contiguous());
        close(&matmul(&at, &b).unwrap(), &at.matmul(&b).unwrap());
        close(&matmul(&a, &bt).unwrap(), &a.matmul(&bt).unwrap());
        close(&matmul(&at, &bt).unwrap(), &at.matmul(&bt).unwrap());
        let inner = t(40, 19, 4.0).narrow(0, 3, 37).unwrap();
        close(&matmul(&inner, &b).unwrap(), &inner.matmul(&b).unwrap());
        let f64 = |x: &Tensor| x.to_dtype(DType::F64).unwrap();
        let got = matmul(&f64(&a), &f64(&b)).unwrap();
        close(&got.to_dtype(DType::F32).unwrap(), &a.matmul(&b).unwrap());
        let empty = matmul(&t(4, 0, 0.0), &t(0, 3, 0.0)).unwrap();
        assert_eq!(empty.to_vec2::<f32>().unwrap(), vec![vec![0.0; 3]; 4]);
        assert!(matmul(&a, &a).is_err());
    }

    /// The fused epilogue equals candle's ops for every activation, and f64 (the tensor-op
    /// path) gives the same values.
    #[test]
    fn bias_act_matches_candle_ops() {
        let d = Device::Cpu;
        let x = Tensor::new(&[[1f32, -2.0, 3.0], [-4.0, 5.0, -6.0]], &d).unwrap();
        let b = Tensor::new(&[0.5f32, 1.0, -10.0], &d).unwrap();
        let y = x.broadcast_add(&b).unwrap();
        for (act, want) in [
            (None, y.clone()),
            (Some(Activation::Relu), y.relu().unwrap()),
            (Some(Activation::Tanh), y.tanh().unwrap()),
        ] {
            let want = want.to_vec2::<f32>().unwrap();
            let x_copy = x.copy().unwrap();
            let got = bias_act(x_copy, &b, act).unwrap().to_vec2::<f32>().unwrap();
            for (g, w) in got.iter().flatten().zip(want.iter().flatten()) {
                assert!((g - w).abs() <= 1e-6, "{act:?}: {got:?} vs {want:?}");
            }
            let x64 = x.to_dtype(DType::F64).unwrap();
            let b64 = b.to_dtype(DType::F64).unwrap();
            let got = bias_act(x64, &b64, act).unwrap().to_vec2::<f64>().unwrap();
            for (g, w) in got.iter().flatten().zip(want.iter().flatten()) {
                assert!((g - *w as f64).abs() <= 1e-6, "{act:?} f64: {got:?}");
            }
        }
    }

    /// The fused Adam step locks four storages one inside the other, so it must see aliasing:
    /// a clone shares its tensor's storage, a copy does not.
    #[test]
    fn distinct_storages_sees_shared_ones() {
        let a = Tensor::new(&[1f32, 2.0], &Device::Cpu).unwrap();
        let (clone, copy) = (a.clone(), a.copy().unwrap());
        assert!(distinct_storages([&a, &copy]));
        assert!(!distinct_storages([&a, &copy, &clone]));
        assert!(!distinct_storages([&a, &a.narrow(0, 1, 1).unwrap()]));
    }

    #[test]
    fn polyak_moves_target_by_tau() {
        let d = Device::Cpu;
        let mut t = Tensor::new(&[0f32, 10.0], &d).unwrap();
        let s = Tensor::new(&[1f32, 0.0], &d).unwrap();
        polyak_update(vec![&mut t], vec![&s], 0.1).unwrap();
        let v = t.to_vec1::<f32>().unwrap();
        assert!((v[0] - 0.1).abs() < 1e-7 && (v[1] - 9.0).abs() < 1e-6);
    }
}
