//! Fused elementwise kernels for the update step: a layer's bias-and-activation epilogue, the
//! activation backward (ReLU, tanh), Adam's moment and parameter updates, and Polyak averaging.
//!
//! On the CPU each is one pass over contiguous f32 memory, in place where the result replaces
//! its input. On other devices, and for other dtypes (the tabular IRL runs its MLP in f64), the
//! same arithmetic runs as ordinary candle tensor ops.

use super::adam::{adam_param, first_moment, second_moment, AdamStep};
use super::Activation;
use candle_core::{
    bail, CpuStorage, CustomOp1, CustomOp2, DType, InplaceOp2, InplaceOp3, Layout, Result, Shape,
    Tensor,
};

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

struct Transpose;

impl CustomOp1 for Transpose {
    fn name(&self) -> &'static str {
        "transpose-2d"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice(s, l)?;
        let (r, c) = l.shape().dims2()?;
        let mut out = vec![0f32; r * c];
        // Blocks of 16 rows × 16 columns keep both the reads and the writes within cache lines.
        const B: usize = 16;
        for i0 in (0..r).step_by(B) {
            let i1 = (i0 + B).min(r);
            for j0 in (0..c).step_by(B) {
                let j1 = (j0 + B).min(c);
                for i in i0..i1 {
                    let row = &x[i * c + j0..i * c + j1];
                    for (dj, &v) in row.iter().enumerate() {
                        out[(j0 + dj) * r + i] = v;
                    }
                }
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((c, r))))
    }
}

/// A contiguous transpose of a 2-D tensor. gemm runs several times slower on a transposed
/// (strided) operand than a blocked copy followed by a contiguous matmul.
pub fn transpose(t: &Tensor) -> Result<Tensor> {
    if t.device().is_cpu() && t.is_contiguous() && t.dtype() == DType::F32 {
        t.apply_op1_no_bwd(&Transpose)
    } else {
        t.t()?.contiguous()
    }
}

struct BiasAct {
    act: Option<Activation>,
}

/// `f(x + b)` on every row of `x` (rows of `b.len()`), `f` inlined so the loop vectorizes.
fn rows_plus_bias(x: &[f32], b: &[f32], f: impl Fn(f32) -> f32) -> Vec<f32> {
    let mut out = Vec::with_capacity(x.len());
    if b.is_empty() {
        return out; // rows of width 0
    }
    for row in x.chunks_exact(b.len()) {
        out.extend(row.iter().zip(b).map(|(v, b)| f(v + b)));
    }
    out
}

impl CustomOp2 for BiasAct {
    fn name(&self) -> &'static str {
        "bias-act"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, b) = (f32_slice(s1, l1)?, f32_slice(s2, l2)?);
        let (_, n) = l1.shape().dims2()?;
        if b.len() != n {
            bail!("bias-act: bias of {} for rows of {n}", b.len());
        }
        let out = match self.act {
            None => rows_plus_bias(x, b, |v| v),
            Some(Activation::Relu) => rows_plus_bias(x, b, |v| v.max(0.0)),
            Some(Activation::Tanh) => rows_plus_bias(x, b, f32::tanh),
        };
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// `x + b` on every row, then the activation `act` (none for an output layer): a layer's
/// epilogue in one pass.
pub fn bias_act(x: &Tensor, b: &Tensor, act: Option<Activation>) -> Result<Tensor> {
    if x.device().is_cpu()
        && x.dtype() == DType::F32
        && b.dtype() == DType::F32
        && x.is_contiguous()
        && b.is_contiguous()
        && x.rank() == 2
    {
        x.apply_op2_no_bwd(b, &BiasAct { act })
    } else {
        let y = x.broadcast_add(b)?;
        match act {
            None => Ok(y),
            Some(Activation::Relu) => y.relu(),
            Some(Activation::Tanh) => y.tanh(),
        }
    }
}

struct ReluBackward;

impl CustomOp2 for ReluBackward {
    fn name(&self) -> &'static str {
        "relu-backward"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (da, a) = (f32_slice(s1, l1)?, f32_slice(s2, l2)?);
        if da.len() != a.len() {
            bail!("relu-backward: {} vs {} elements", da.len(), a.len());
        }
        let out: Vec<f32> = da
            .iter()
            .zip(a)
            .map(|(&g, &x)| if x > 0.0 { g } else { 0.0 })
            .collect();
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// `da ⊙ [a > 0]`: the gradient through a ReLU whose output was `a`.
pub fn relu_backward(da: &Tensor, a: &Tensor) -> Result<Tensor> {
    if fused(da, a) {
        da.apply_op2_no_bwd(a, &ReluBackward)
    } else {
        da * a.gt(&a.zeros_like()?)?.to_dtype(da.dtype())?
    }
}

struct TanhBackward;

impl CustomOp2 for TanhBackward {
    fn name(&self) -> &'static str {
        "tanh-backward"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (da, a) = (f32_slice(s1, l1)?, f32_slice(s2, l2)?);
        if da.len() != a.len() {
            bail!("tanh-backward: {} vs {} elements", da.len(), a.len());
        }
        let out: Vec<f32> = da.iter().zip(a).map(|(&g, &y)| g * (1.0 - y * y)).collect();
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// `da ⊙ (1 − a²)`: the gradient through a tanh whose output was `a`.
pub fn tanh_backward(da: &Tensor, a: &Tensor) -> Result<Tensor> {
    if fused(da, a) {
        da.apply_op2_no_bwd(a, &TanhBackward)
    } else {
        da * a.sqr()?.affine(-1.0, 1.0)?
    }
}

/// The gradient through the activation `act` whose output was `a`.
pub fn activation_backward(da: &Tensor, a: &Tensor, act: Activation) -> Result<Tensor> {
    match act {
        Activation::Relu => relu_backward(da, a),
        Activation::Tanh => tanh_backward(da, a),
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

/// `dst ← β·dst + (1 − β)·g` (the first moment) or `… ·g²` (the second), by Adam's rule.
struct Moment {
    beta: f32,
    second: bool,
}

impl InplaceOp2 for Moment {
    fn name(&self) -> &'static str {
        "adam-moment"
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
            bail!("adam-moment: {} vs {} elements", dst.len(), src.len());
        }
        let (b, c) = (self.beta, 1.0 - self.beta);
        if self.second {
            for (v, &g) in dst.iter_mut().zip(src) {
                *v = second_moment(*v, g, b, c);
            }
        } else {
            for (m, &g) in dst.iter_mut().zip(src) {
                *m = first_moment(*m, g, b, c);
            }
        }
        Ok(())
    }
}

/// `θ ← decay·θ − step·m / (sqrt(v)·inv_sqrt_bc2 + eps)`, by Adam's rule.
struct AdamApply {
    step: AdamStep<f32>,
}

impl InplaceOp3 for AdamApply {
    fn name(&self) -> &'static str {
        "adam-apply"
    }
    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<()> {
        let m = f32_slice(s2, l2)?;
        let v = f32_slice(s3, l3)?;
        let p = f32_slice_mut(s1, l1)?;
        if p.len() != m.len() || p.len() != v.len() {
            bail!("adam-apply: mismatched lengths");
        }
        let s = &self.step;
        for ((p, &m), &v) in p.iter_mut().zip(m).zip(v) {
            *p = adam_param(*p, m, v, s);
        }
        Ok(())
    }
}

/// `m ← β1·m + (1−β1)·g` and `v ← β2·v + (1−β2)·g²`, in place on the CPU.
pub(crate) fn adam_moments(
    m: &mut Tensor,
    v: &mut Tensor,
    g: &Tensor,
    b1: f64,
    b2: f64,
) -> Result<()> {
    if fused(m, g) && fused(v, g) {
        let (beta1, beta2) = (b1 as f32, b2 as f32);
        m.inplace_op2(
            g,
            &Moment {
                beta: beta1,
                second: false,
            },
        )?;
        v.inplace_op2(
            g,
            &Moment {
                beta: beta2,
                second: true,
            },
        )?;
    } else {
        *m = ((&*m * b1)? + (g * (1.0 - b1))?)?;
        *v = ((&*v * b2)? + (g.sqr()? * (1.0 - b2))?)?;
    }
    Ok(())
}

/// `θ ← decay·θ − step·m / (sqrt(v)·inv_sqrt_bc2 + eps)`, in place on the CPU.
pub(crate) fn adam_apply(
    p: &mut Tensor,
    m: &Tensor,
    v: &Tensor,
    step: AdamStep<f64>,
) -> Result<()> {
    if fused(p, m) && fused(p, v) {
        p.inplace_op3(
            m,
            v,
            &AdamApply {
                step: step.to_f32(),
            },
        )
    } else {
        let denom = ((v.sqrt()? * step.inv_sqrt_bc2)? + step.eps)?;
        *p = ((&*p * step.decay)? - ((m / denom)? * step.step)?)?;
        Ok(())
    }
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
        let (keep, take) = (1.0 - self.tau, self.tau);
        for (t, &s) in dst.iter_mut().zip(src) {
            *t = keep * *t + take * s;
        }
        Ok(())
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

    #[test]
    fn relu_backward_masks_non_positive_inputs() {
        let d = Device::Cpu;
        let da = Tensor::new(&[[1f32, 2.0, 3.0]], &d).unwrap();
        let a = Tensor::new(&[[0.5f32, 0.0, -1.0]], &d).unwrap();
        let out = relu_backward(&da, &a).unwrap().to_vec2::<f32>().unwrap();
        assert_eq!(out, vec![vec![1.0, 0.0, 0.0]]);
    }

    #[test]
    fn tanh_backward_scales_by_one_minus_the_square() {
        let d = Device::Cpu;
        let da = Tensor::new(&[[1f32, 2.0, 3.0]], &d).unwrap();
        let a = Tensor::new(&[[0.5f32, 0.0, -1.0]], &d).unwrap();
        let out = tanh_backward(&da, &a).unwrap().to_vec2::<f32>().unwrap();
        assert_eq!(out, vec![vec![0.75, 2.0, 0.0]]);
        // The tensor-op path (f64) agrees.
        let out = tanh_backward(
            &da.to_dtype(DType::F64).unwrap(),
            &a.to_dtype(DType::F64).unwrap(),
        )
        .unwrap()
        .to_vec2::<f64>()
        .unwrap();
        assert_eq!(out, vec![vec![0.75, 2.0, 0.0]]);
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
            let got = bias_act(&x, &b, act).unwrap().to_vec2::<f32>().unwrap();
            for (g, w) in got.iter().flatten().zip(want.iter().flatten()) {
                assert!((g - w).abs() <= 1e-6, "{act:?}: {got:?} vs {want:?}");
            }
            let x64 = x.to_dtype(DType::F64).unwrap();
            let b64 = b.to_dtype(DType::F64).unwrap();
            let got = bias_act(&x64, &b64, act).unwrap().to_vec2::<f64>().unwrap();
            for (g, w) in got.iter().flatten().zip(want.iter().flatten()) {
                assert!((g - *w as f64).abs() <= 1e-6, "{act:?} f64: {got:?}");
            }
        }
    }

    #[test]
    fn transpose_matches_candle() {
        let d = Device::Cpu;
        let x = Tensor::arange(0f32, 70.0 * 45.0, &d)
            .unwrap()
            .reshape((70, 45))
            .unwrap();
        let want = x
            .t()
            .unwrap()
            .contiguous()
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        assert_eq!(transpose(&x).unwrap().to_vec2::<f32>().unwrap(), want);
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
