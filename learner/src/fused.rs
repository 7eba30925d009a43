//! Fused kernels (`csrc/fused.cpp`, compiled by the build script against
//! libtorch's headers) for what dominates an update on a CPU:
//!
//! - [`layer_norm_affine_relu`]: the critics' LayerNorm, per-member affine
//!   and ReLU as one pass forward and one pass backward (libtorch runs them
//!   as separate kernels, about a dozen passes over the activation), an
//!   autograd function, so gradients reach the input, gamma and beta. On
//!   CUDA or for non-fp32 inputs it composes libtorch's ops instead.
//! - [`adam_step`]: Adam over a list of parameters with libtorch's fused
//!   kernel (per tensor one pass over parameter, gradient and moments).
//! - [`lerp_all`]: the target critic's Polyak average as one foreach call.
//! - [`shift_images`]: DrQ's random shift (replicate padding) as row copies.

use std::ffi::{CStr, c_char, c_int};

use tch::Tensor;
use torch_sys::C_tensor;

unsafe extern "C" {
    fn ap_layer_norm_affine_relu(
        x: *const C_tensor,
        gamma: *const C_tensor,
        beta: *const C_tensor,
        eps: f64,
        out: *mut *mut C_tensor,
        err: *mut c_char,
        err_len: usize,
    ) -> c_int;
    fn ap_adam_step(
        params: *const *const C_tensor,
        grads: *const *const C_tensor,
        exp_avgs: *const *const C_tensor,
        exp_avg_sqs: *const *const C_tensor,
        n: usize,
        step: i64,
        lr: f64,
        beta1: f64,
        beta2: f64,
        eps: f64,
        err: *mut c_char,
        err_len: usize,
    ) -> c_int;
    fn ap_shift_images(
        images: *const C_tensor,
        shifts: *const C_tensor,
        out: *mut *mut C_tensor,
        err: *mut c_char,
        err_len: usize,
    ) -> c_int;
    fn ap_lerp_all(
        targets: *const *const C_tensor,
        sources: *const *const C_tensor,
        n: usize,
        weight: f64,
        err: *mut c_char,
        err_len: usize,
    ) -> c_int;
}

/// A fused op was refused by libtorch (shapes, dtypes, devices).
#[derive(Debug, thiserror::Error)]
#[error("{op}: {message}")]
pub struct FusedOpError {
    /// Which op.
    pub op: &'static str,
    /// libtorch's message.
    pub message: String,
}

/// Runs one entry point with an error buffer and turns a failure into
/// [`FusedOpError`] with the C++ side's message.
fn call(op: &'static str, f: impl FnOnce(*mut c_char, usize) -> c_int) -> Result<(), FusedOpError> {
    let mut err = vec![0 as c_char; 4096];
    if f(err.as_mut_ptr(), err.len()) == 0 {
        return Ok(());
    }
    // SAFETY: the C++ side always leaves a NUL-terminated string in the buffer.
    let message = unsafe { CStr::from_ptr(err.as_ptr()) }
        .to_string_lossy()
        .trim()
        .to_owned();
    Err(FusedOpError { op, message })
}

/// [`call`] for an entry point that hands back a new tensor through its
/// `out` argument; the returned Tensor owns it.
fn returning(
    op: &'static str,
    f: impl FnOnce(*mut *mut C_tensor, *mut c_char, usize) -> c_int,
) -> Result<Tensor, FusedOpError> {
    let mut out: *mut C_tensor = std::ptr::null_mut();
    call(op, |err, len| f(&mut out, err, len))?;
    if out.is_null() {
        return Err(FusedOpError {
            op,
            message: "returned no tensor".to_owned(),
        });
    }
    // SAFETY: on success the C++ side stored a tensor it allocated with
    // `new`, which nothing else owns; tch frees it when the Tensor drops.
    Ok(unsafe { Tensor::from_ptr(out) })
}

fn pointers(tensors: &[&Tensor]) -> Vec<*const C_tensor> {
    tensors.iter().map(|t| t.as_ptr()).collect()
}

/// `relu(layer_norm(x) * gamma + beta)` over the last dimension of `x`
/// (no affine inside the norm, eps as given). `gamma`/`beta` are either
/// `[H]` (shared by every row) or `[E, 1, H]` with `x: [E, B, H]` (one
/// affine per ensemble member). Differentiable in `x`, `gamma` and `beta`.
pub fn layer_norm_affine_relu(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    eps: f64,
) -> Result<Tensor, FusedOpError> {
    returning("layer_norm_affine_relu", |out, err, len| {
        // SAFETY: the three tensors outlive the call.
        unsafe {
            ap_layer_norm_affine_relu(
                x.as_ptr(),
                gamma.as_ptr(),
                beta.as_ptr(),
                eps,
                out,
                err,
                len,
            )
        }
    })
}

/// `images: [B, C, H, W]` (CPU, any dtype) moved by whole pixels, sample
/// `i` by `shifts[i] = (dx, dy)` (`[B, 2]` integers), the edge pixels
/// repeated: `out[i, c, y, x] = images[i, c, clamp(y + dy), clamp(x + dx)]`.
/// Not differentiable (it moves observations, not activations).
pub fn shift_images(images: &Tensor, shifts: &Tensor) -> Result<Tensor, FusedOpError> {
    returning("shift_images", |out, err, len| {
        // SAFETY: both tensors outlive the call.
        unsafe { ap_shift_images(images.as_ptr(), shifts.as_ptr(), out, err, len) }
    })
}

/// Adam's hyperparameters (PyTorch's semantics, no weight decay).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamHyper {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Denominator epsilon.
    pub eps: f64,
}

/// One Adam step, the `step`-th (from 1), on every parameter in place from
/// its gradient and its moment estimates (updated in place too).
pub fn adam_step(
    params: &[&Tensor],
    grads: &[&Tensor],
    exp_avgs: &[&Tensor],
    exp_avg_sqs: &[&Tensor],
    step: u64,
    hyper: AdamHyper,
) -> Result<(), FusedOpError> {
    let n = params.len();
    if [grads.len(), exp_avgs.len(), exp_avg_sqs.len()] != [n; 3] {
        return Err(FusedOpError {
            op: "adam_step",
            message: format!(
                "{n} parameters but {} gradients, {} first and {} second moments",
                grads.len(),
                exp_avgs.len(),
                exp_avg_sqs.len()
            ),
        });
    }
    let step = i64::try_from(step).map_err(|_| FusedOpError {
        op: "adam_step",
        message: format!("step {step} out of range"),
    })?;
    let (p, g, m, v) = (
        pointers(params),
        pointers(grads),
        pointers(exp_avgs),
        pointers(exp_avg_sqs),
    );
    call("adam_step", |err, len| {
        // SAFETY: four arrays of `n` live tensors for the duration of the call.
        unsafe {
            ap_adam_step(
                p.as_ptr(),
                g.as_ptr(),
                m.as_ptr(),
                v.as_ptr(),
                n,
                step,
                hyper.lr,
                hyper.beta1,
                hyper.beta2,
                hyper.eps,
                err,
                len,
            )
        }
    })
}

/// `targets[i] += weight * (sources[i] - targets[i])` for every pair, in place.
pub fn lerp_all(targets: &[&Tensor], sources: &[&Tensor], weight: f64) -> Result<(), FusedOpError> {
    if targets.len() != sources.len() {
        return Err(FusedOpError {
            op: "lerp_all",
            message: format!("{} targets but {} sources", targets.len(), sources.len()),
        });
    }
    let (t, s) = (pointers(targets), pointers(sources));
    call("lerp_all", |err, len| {
        // SAFETY: two arrays of live tensors of the given length.
        unsafe { ap_lerp_all(t.as_ptr(), s.as_ptr(), t.len(), weight, err, len) }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    /// The same function from libtorch's separate ops.
    fn reference(x: &Tensor, gamma: &Tensor, beta: &Tensor) -> Tensor {
        let h = x.size()[x.dim() - 1];
        beta.addcmul(
            &x.layer_norm([h], None::<Tensor>, None::<Tensor>, 1e-5, false),
            gamma,
        )
        .relu()
    }

    /// Forward and every gradient of the fused op against the reference.
    fn check(x_shape: &[i64], param_shape: &[i64], params_learn: bool) {
        let opts = (Kind::Float, Device::Cpu);
        let x = Tensor::randn(x_shape, opts).set_requires_grad(true);
        let gamma = (Tensor::rand(param_shape, opts) + 0.5).set_requires_grad(params_learn);
        let beta = (Tensor::randn(param_shape, opts) * 0.5).set_requires_grad(params_learn);
        // A weighted sum, so every output element has its own gradient.
        let weights = Tensor::randn(x_shape, opts);
        let fused = layer_norm_affine_relu(&x, &gamma, &beta, 1e-5).expect("fused");
        let plain = reference(&x, &gamma, &beta);
        assert_eq!(fused.size(), plain.size());
        assert!(max_diff(&fused, &plain) < 1e-5, "forward {x_shape:?}");
        let inputs: Vec<&Tensor> = if params_learn {
            vec![&x, &gamma, &beta]
        } else {
            vec![&x]
        };
        let loss = |y: &Tensor| (y * &weights).sum(Kind::Float);
        let gf = Tensor::run_backward(&[loss(&fused)], &inputs, false, false);
        let gp = Tensor::run_backward(&[loss(&plain)], &inputs, false, false);
        for (i, (a, b)) in gf.iter().zip(&gp).enumerate() {
            assert_eq!(a.size(), b.size(), "gradient {i} shape");
            let d = max_diff(a, b);
            assert!(d < 1e-4, "gradient {i} of {x_shape:?} differs by {d}");
        }
    }

    #[test]
    fn the_fused_layer_norm_matches_libtorch_forward_and_backward() {
        tch::manual_seed(11);
        // Per-member affine; rows and features not multiples of the task
        // or vector sizes.
        check(&[3, 37, 19], &[3, 1, 19], true);
        check(&[10, 256, 256], &[10, 1, 256], true);
        // One affine shared by every row.
        check(&[45, 33], &[33], true);
        // Frozen affine (the actor step): only the input's gradient.
        check(&[4, 70, 64], &[4, 1, 64], false);
    }

    #[test]
    fn inputs_the_kernel_does_not_cover_take_libtorchs_ops_with_the_same_result() {
        // fp64 on the CPU goes the way CUDA tensors go: libtorch's separate ops.
        tch::manual_seed(13);
        let opts = (Kind::Float, Device::Cpu);
        let x = Tensor::randn([3, 20, 16], opts);
        let gamma = Tensor::rand([3, 1, 16], opts) + 0.5;
        let beta = Tensor::randn([3, 1, 16], opts);
        let fused = layer_norm_affine_relu(&x, &gamma, &beta, 1e-5).expect("fp32");
        let to64 = |t: &Tensor| t.to_kind(Kind::Double).set_requires_grad(true);
        let (x64, gamma64, beta64) = (to64(&x), to64(&gamma), to64(&beta));
        let composed = layer_norm_affine_relu(&x64, &gamma64, &beta64, 1e-5).expect("fp64");
        assert_eq!(composed.kind(), Kind::Double);
        assert!(max_diff(&composed.to_kind(Kind::Float), &fused) < 1e-5);
        let grads = Tensor::run_backward(
            &[composed.sum(Kind::Double)],
            &[&x64, &gamma64, &beta64],
            false,
            false,
        );
        assert!(grads.iter().all(|g| g.defined() && g.size().len() == 3));
    }

    #[test]
    fn a_nan_activation_stays_nan_so_the_loss_check_sees_it() {
        let opts = (Kind::Float, Device::Cpu);
        let x = Tensor::randn([2, 4, 8], opts);
        let _ = x.get(1).get(2).get(3).fill_(f64::NAN);
        let y = layer_norm_affine_relu(
            &x,
            &Tensor::ones([2, 1, 8], opts),
            &Tensor::zeros([2, 1, 8], opts),
            1e-5,
        )
        .expect("fused");
        assert!(y.get(1).get(2).isnan().all().int64_value(&[]) == 1, "{y}");
        assert_eq!(
            y.isnan().sum(Kind::Int64).int64_value(&[]),
            8,
            "one row only"
        );
    }

    #[test]
    fn the_fused_layer_norm_names_mismatched_shapes() {
        let opts = (Kind::Float, Device::Cpu);
        let x = Tensor::zeros([2, 5, 8], opts);
        let err = layer_norm_affine_relu(
            &x,
            &Tensor::ones([3, 1, 8], opts),
            &Tensor::zeros([3, 1, 8], opts),
            1e-5,
        )
        .expect_err("3 members for x of 2");
        assert!(err.to_string().contains("[2, 5, 8]"), "{err}");
        let err = layer_norm_affine_relu(
            &x,
            &Tensor::ones([7], opts),
            &Tensor::zeros([7], opts),
            1e-5,
        )
        .expect_err("7 features for 8");
        assert!(err.to_string().contains("[7]"), "{err}");
    }

    #[test]
    fn adam_step_follows_pytorch_adam_over_several_steps() {
        tch::manual_seed(12);
        let opts = (Kind::Float, Device::Cpu);
        let hyper = AdamHyper {
            lr: 0.01,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        };
        let params = [Tensor::randn([4, 3], opts), Tensor::randn([7], opts)];
        let moments: Vec<(Tensor, Tensor)> = params
            .iter()
            .map(|p| (p.zeros_like(), p.zeros_like()))
            .collect();
        let mut expected: Vec<(Tensor, Tensor, Tensor)> = params
            .iter()
            .map(|p| (p.copy(), p.zeros_like(), p.zeros_like()))
            .collect();
        for step in 1..=3u64 {
            let grads: Vec<Tensor> = params.iter().map(|p| p.randn_like()).collect();
            adam_step(
                &params.iter().collect::<Vec<_>>(),
                &grads.iter().collect::<Vec<_>>(),
                &moments.iter().map(|(m, _)| m).collect::<Vec<_>>(),
                &moments.iter().map(|(_, v)| v).collect::<Vec<_>>(),
                step,
                hyper,
            )
            .expect("adam");
            let t = step as i32;
            for ((p, m, v), g) in expected.iter_mut().zip(&grads) {
                *m = &*m * hyper.beta1 + g * (1.0 - hyper.beta1);
                *v = &*v * hyper.beta2 + g.square() * (1.0 - hyper.beta2);
                let m_hat = &*m / (1.0 - hyper.beta1.powi(t));
                let v_hat = &*v / (1.0 - hyper.beta2.powi(t));
                *p = &*p - m_hat / (v_hat.sqrt() + hyper.eps) * hyper.lr;
            }
        }
        for (p, (e, _, _)) in params.iter().zip(&expected) {
            assert!(max_diff(p, e) < 1e-6, "{}", max_diff(p, e));
        }
        let err = adam_step(&[&params[0]], &[], &[], &[], 1, hyper).expect_err("no gradient");
        assert!(
            err.to_string().contains("1 parameters but 0 gradients"),
            "{err}"
        );
    }

    #[test]
    fn shift_images_moves_each_sample_and_repeats_the_edges() {
        // 2 samples of one 3x4 plane: 0..12 row by row.
        let images = Tensor::arange(24, (Kind::Uint8, Device::Cpu)).view([2, 1, 3, 4]);
        // Sample 0: one right (dx = 1) and one up (dy = -1); sample 1: two left.
        let shifts = Tensor::from_slice(&[1i64, -1, -2, 0]).view([2, 2]);
        let out = shift_images(&images, &shifts).expect("shift");
        assert_eq!(out.kind(), Kind::Uint8);
        let got = Vec::<u8>::try_from(out.view([-1])).expect("vec");
        #[rustfmt::skip]
        let want = vec![
            1, 2, 3, 3,    1, 2, 3, 3,    5, 6, 7, 7,
            12, 12, 12, 13, 16, 16, 16, 17, 20, 20, 20, 21,
        ];
        assert_eq!(got, want);
        let err = shift_images(&images, &Tensor::zeros([3, 2], (Kind::Int64, Device::Cpu)))
            .expect_err("3 shifts for 2 samples");
        assert!(
            err.to_string().contains("[2, 2]") && err.to_string().contains("[3, 2]"),
            "{err}"
        );
    }

    #[test]
    fn lerp_all_moves_every_target_towards_its_source() {
        let opts = (Kind::Float, Device::Cpu);
        let targets = [Tensor::zeros([3], opts), Tensor::ones([2, 2], opts)];
        let sources = [Tensor::ones([3], opts), Tensor::zeros([2, 2], opts)];
        lerp_all(
            &targets.iter().collect::<Vec<_>>(),
            &sources.iter().collect::<Vec<_>>(),
            0.25,
        )
        .expect("lerp");
        assert!(max_diff(&targets[0], &Tensor::full([3], 0.25, opts)) < 1e-7);
        assert!(max_diff(&targets[1], &Tensor::full([2, 2], 0.75, opts)) < 1e-7);
        let err = lerp_all(&[&targets[0]], &[], 0.5).expect_err("unpaired");
        assert!(err.to_string().contains("1 targets but 0 sources"), "{err}");
    }
}
