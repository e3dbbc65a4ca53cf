//! SGD with momentum and weight decay, PyTorch's formulation (dampening 0): for each parameter
//! `b = momentum b + (grad + wd p)`, `p -= lr b`. Ours rather than tch's so that the momentum
//! buffers can be checkpointed and a resumed run continues exactly.

use tch::Tensor;

/// The optimiser state: one momentum buffer per parameter, in the parameters' order.
#[derive(Debug)]
pub struct Sgd {
    /// Momentum factor.
    pub momentum: f64,
    /// L2 weight decay.
    pub weight_decay: f64,
    /// Momentum buffers.
    pub buffers: Vec<Tensor>,
}

impl Sgd {
    /// Zeroed buffers for `params`.
    pub fn new(params: &[Tensor], momentum: f64, weight_decay: f64) -> Self {
        Self { momentum, weight_decay, buffers: params.iter().map(Tensor::zeros_like).collect() }
    }

    /// Clears the gradients of `params`.
    pub fn zero_grad(params: &[Tensor]) {
        for p in params {
            let mut g = p.grad();
            if g.defined() {
                let _ = g.detach_().zero_();
            }
        }
    }

    /// The global L2 norm of the gradients.
    pub fn grad_norm(params: &[Tensor]) -> f64 {
        params
            .iter()
            .map(|p| p.grad())
            .filter(Tensor::defined)
            .map(|g| g.square().sum(tch::Kind::Double).double_value(&[]))
            .sum::<f64>()
            .sqrt()
    }

    /// One update with learning rate `lr`; gradients are first scaled by `grad_scale`.
    pub fn step(&mut self, params: &[Tensor], lr: f64, grad_scale: f64) {
        tch::no_grad(|| {
            for (p, b) in params.iter().zip(&mut self.buffers) {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let d = g * grad_scale + p * self.weight_decay;
                let _ = b.g_mul_scalar_(self.momentum).g_add_(&d);
                let mut p = p.shallow_clone();
                let _ = p.g_sub_(&(&*b * lr));
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One step on f(p) = sum(p^2) / 2 (grad = p) against the formula by hand.
    #[test]
    fn matches_pytorch_sgd() {
        let p = Tensor::from_slice(&[1.0f64, -2.0]).set_requires_grad(true);
        let params = vec![p.shallow_clone()];
        let mut sgd = Sgd::new(&params, 0.9, 0.1);
        for _ in 0..2 {
            Sgd::zero_grad(&params);
            (&p * &p).sum(tch::Kind::Double).g_mul_scalar(0.5).backward();
            sgd.step(&params, 0.5, 1.0);
        }
        // Step 1: b = 1.1 p0, p1 = p0 (1 - 0.55) = 0.45 p0.
        // Step 2: b = 0.9 * 1.1 p0 + 1.1 * 0.45 p0 = 1.485 p0, p2 = 0.45 p0 - 0.7425 p0 = -0.2925 p0.
        let want = [-0.2925, 0.585];
        for (i, w) in want.iter().enumerate() {
            assert!((p.double_value(&[i as i64]) - w).abs() < 1e-12);
        }
    }
}
