// Fused CPU kernels for the learner's update, called from Rust through
// `learner::fused`. libtorch runs layer norm, the critic ensemble's
// per-member affine and ReLU as separate kernels, each a pass over a
// [members, batch, features] activation that does not fit in the L2 cache;
// on a two-core CPU those passes cost as much as the matrix products. Here
// one pass computes all three forward and one pass their backward. DrQ's
// random shift is a row copy per image plane (libtorch's grid sampler, the
// general way to do it, took 100 ms for a batch of 256 64x64 stacks). Adam
// goes through libtorch's fused kernel (one pass over each parameter, its
// gradient and moments) and the Polyak average through one foreach call.
//
// Every entry point catches C++ exceptions and reports them through an
// error buffer: nothing unwinds into Rust.

#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/csrc/autograd/custom_function.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <exception>
#include <vector>

namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

// The row kernels are compiled for AVX-512 and AVX2 as well as the base
// ISA on x86-64; the loader picks the best one this CPU runs.
#if defined(__x86_64__)
#define ROW_KERNEL __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define ROW_KERNEL
#endif

// One row: its mean and 1/std, then relu(gamma * (x - mean) / std + beta).
ROW_KERNEL
void forward_row(const float* x, const float* gamma, const float* beta, float* y,
                 int64_t h, float eps, float* mean_out, float* rstd_out) {
  float sum = 0.f;
#pragma omp simd reduction(+ : sum)
  for (int64_t i = 0; i < h; ++i) sum += x[i];
  const float mean = sum / static_cast<float>(h);
  float squares = 0.f;
#pragma omp simd reduction(+ : squares)
  for (int64_t i = 0; i < h; ++i) {
    const float d = x[i] - mean;
    squares += d * d;
  }
  const float rstd = 1.f / std::sqrt(squares / static_cast<float>(h) + eps);
#pragma omp simd
  for (int64_t i = 0; i < h; ++i) {
    const float pre = gamma[i] * ((x[i] - mean) * rstd) + beta[i];
    // NaN stays NaN (as torch's relu), so the loss check still sees it.
    y[i] = pre < 0.f ? 0.f : pre;
  }
  *mean_out = mean;
  *rstd_out = rstd;
}

// One row of the backward. The ReLU's mask is recomputed from x with the
// forward's expression, so it is the mask the forward applied.
// With `params`, the row's contributions to dgamma and dbeta are added.
template <bool params>
inline __attribute__((always_inline)) void backward_row_body(
    const float* gy, const float* x, const float* gamma, const float* beta, float mean,
    float rstd, int64_t h, float* dx, float* dgamma, float* dbeta) {
  float s1 = 0.f;
  float s2 = 0.f;
#pragma omp simd reduction(+ : s1, s2)
  for (int64_t i = 0; i < h; ++i) {
    const float xhat = (x[i] - mean) * rstd;
    const float pre = gamma[i] * xhat + beta[i];
    const float gp = pre > 0.f ? gy[i] : 0.f;
    if constexpr (params) {
      dgamma[i] += gp * xhat;
      dbeta[i] += gp;
    }
    const float gx = gp * gamma[i];
    dx[i] = gx;
    s1 += gx;
    s2 += gx * xhat;
  }
  const float a = s1 / static_cast<float>(h);
  const float c = s2 / static_cast<float>(h);
#pragma omp simd
  for (int64_t i = 0; i < h; ++i) {
    const float xhat = (x[i] - mean) * rstd;
    dx[i] = rstd * (dx[i] - a - xhat * c);
  }
}

// The backward of a row whose gamma and beta need gradients.
ROW_KERNEL
void backward_row_params(const float* gy, const float* x, const float* gamma,
                         const float* beta, float mean, float rstd, int64_t h, float* dx,
                         float* dgamma, float* dbeta) {
  backward_row_body<true>(gy, x, gamma, beta, mean, rstd, h, dx, dgamma, dbeta);
}

// The backward of a row whose gamma and beta are frozen (the actor step).
ROW_KERNEL
void backward_row_input(const float* gy, const float* x, const float* gamma,
                        const float* beta, float mean, float rstd, int64_t h, float* dx) {
  backward_row_body<false>(gy, x, gamma, beta, mean, rstd, h, dx, nullptr, nullptr);
}

// Rows per backward task: a task's dgamma/dbeta partial sums are reduced
// afterwards, so tasks never write the same memory.
constexpr int64_t kRowsPerTask = 32;

struct Layout {
  int64_t members;  // E: distinct (gamma, beta) pairs
  int64_t rows;     // rows per member
  int64_t features; // H
};

Layout layout_of(const at::Tensor& x, const at::Tensor& gamma, const at::Tensor& beta) {
  TORCH_CHECK(x.dim() >= 1, "fused layer norm: x must have a feature dimension");
  const int64_t h = x.size(-1);
  TORCH_CHECK(h > 0, "fused layer norm: zero features");
  TORCH_CHECK(gamma.numel() > 0, "fused layer norm: empty gamma ", gamma.sizes());
  TORCH_CHECK(gamma.sizes() == beta.sizes(), "fused layer norm: gamma ", gamma.sizes(),
              " and beta ", beta.sizes(), " differ");
  TORCH_CHECK(gamma.size(-1) == h, "fused layer norm: gamma ", gamma.sizes(),
              " does not match x ", x.sizes(), " in the last dimension");
  const int64_t members = gamma.numel() / h;
  if (members > 1) {
    TORCH_CHECK(gamma.dim() == 3 && gamma.size(1) == 1 && x.dim() == 3 &&
                    x.size(0) == members,
                "fused layer norm: per-member gamma ", gamma.sizes(),
                " needs x [", members, ", rows, ", h, "], got ", x.sizes());
  }
  return {members, x.numel() / (members * h), h};
}

struct LayerNormAffineRelu : public torch::autograd::Function<LayerNormAffineRelu> {
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& x_in,
                            const at::Tensor& gamma_in, const at::Tensor& beta_in,
                            double eps) {
    const at::Tensor x = x_in.contiguous();
    const at::Tensor gamma = gamma_in.contiguous();
    const at::Tensor beta = beta_in.contiguous();
    const Layout l = layout_of(x, gamma, beta);
    at::Tensor y = at::empty_like(x);
    // Row statistics: [0] the means, [1] the reciprocal standard deviations.
    at::Tensor stats = at::empty({2, l.members * l.rows}, x.options());
    const float* xp = x.const_data_ptr<float>();
    const float* gp = gamma.const_data_ptr<float>();
    const float* bp = beta.const_data_ptr<float>();
    float* yp = y.data_ptr<float>();
    float* mp = stats.data_ptr<float>();
    float* rp = mp + l.members * l.rows;
    const float e = static_cast<float>(eps);
    at::parallel_for(0, l.members * l.rows, 16, [&](int64_t begin, int64_t end) {
      for (int64_t r = begin; r < end; ++r) {
        const int64_t m = r / l.rows;
        forward_row(xp + r * l.features, gp + m * l.features, bp + m * l.features,
                    yp + r * l.features, l.features, e, mp + r, rp + r);
      }
    });
    ctx->save_for_backward({x, gamma, beta, stats});
    return y;
  }

  static variable_list backward(AutogradContext* ctx, variable_list grad_outputs) {
    const auto saved = ctx->get_saved_variables();
    const at::Tensor& x = saved[0];
    const at::Tensor& gamma = saved[1];
    const at::Tensor& beta = saved[2];
    const at::Tensor& stats = saved[3];
    const at::Tensor gy = grad_outputs[0].contiguous();
    const Layout l = layout_of(x, gamma, beta);
    const bool params = ctx->needs_input_grad(1) || ctx->needs_input_grad(2);

    at::Tensor dx = at::empty_like(x);
    const int64_t blocks = (l.rows + kRowsPerTask - 1) / kRowsPerTask;
    const int64_t tasks = l.members * blocks;
    // Partial sums per task: [members, blocks, {dgamma, dbeta}, features].
    at::Tensor partial = params ? at::zeros({l.members, blocks, 2, l.features}, x.options())
                                : at::Tensor();
    const float* gyp = gy.const_data_ptr<float>();
    const float* xp = x.const_data_ptr<float>();
    const float* gp = gamma.const_data_ptr<float>();
    const float* bp = beta.const_data_ptr<float>();
    const float* mp = stats.const_data_ptr<float>();
    const float* rp = mp + l.members * l.rows;
    float* dxp = dx.data_ptr<float>();
    float* pp = params ? partial.data_ptr<float>() : nullptr;
    at::parallel_for(0, tasks, 1, [&](int64_t begin, int64_t end) {
      for (int64_t t = begin; t < end; ++t) {
        const int64_t m = t / blocks;
        const int64_t first = m * l.rows + (t % blocks) * kRowsPerTask;
        const int64_t last = std::min(first + kRowsPerTask, (m + 1) * l.rows);
        float* dg = params ? pp + t * 2 * l.features : nullptr;
        float* db = params ? dg + l.features : nullptr;
        for (int64_t r = first; r < last; ++r) {
          const int64_t o = r * l.features;
          if (params) {
            backward_row_params(gyp + o, xp + o, gp + m * l.features, bp + m * l.features,
                                mp[r], rp[r], l.features, dxp + o, dg, db);
          } else {
            backward_row_input(gyp + o, xp + o, gp + m * l.features, bp + m * l.features,
                               mp[r], rp[r], l.features, dxp + o);
          }
        }
      }
    });
    at::Tensor dgamma;
    at::Tensor dbeta;
    if (params) {
      const at::Tensor sums = partial.sum(1);  // [members, 2, features]
      dgamma = sums.select(1, 0).reshape(gamma.sizes());
      dbeta = sums.select(1, 1).reshape(beta.sizes());
    }
    return {dx, dgamma, dbeta, at::Tensor()};
  }
};

// The same function from libtorch's separate ops: the path for devices and
// dtypes the kernel above does not cover (CUDA, bf16 activations).
at::Tensor reference(const at::Tensor& x, const at::Tensor& gamma, const at::Tensor& beta,
                     double eps) {
  const int64_t h = x.size(-1);
  const at::Tensor normed =
      at::layer_norm(x, at::IntArrayRef(&h, 1), std::nullopt, std::nullopt, eps, false);
  return at::addcmul(beta, normed, gamma).relu_();
}

// One [H, W] plane shifted by (dx, dy) whole pixels with the edge pixels
// repeated (replicate padding): out[y][x] = in[clamp(y + dy)][clamp(x + dx)].
// Works on raw bytes, so any dtype of `element` bytes.
void shift_plane(const uint8_t* in, uint8_t* out, int64_t h, int64_t w, int64_t element,
                 int64_t dx, int64_t dy) {
  const int64_t row = w * element;
  // Destination columns [lo, hi) come straight from source columns [lo + dx, hi + dx).
  const int64_t lo = std::clamp<int64_t>(-dx, 0, w);
  const int64_t hi = std::clamp<int64_t>(w - dx, lo, w);
  for (int64_t y = 0; y < h; ++y) {
    const uint8_t* src = in + std::clamp<int64_t>(y + dy, 0, h - 1) * row;
    uint8_t* dst = out + y * row;
    for (int64_t x = 0; x < lo; ++x) std::memcpy(dst + x * element, src, element);
    if (hi > lo) {
      std::memcpy(dst + lo * element, src + (lo + dx) * element, (hi - lo) * element);
    }
    for (int64_t x = hi; x < w; ++x) {
      std::memcpy(dst + x * element, src + (w - 1) * element, element);
    }
  }
}

void report(const char* what, char* err, size_t err_len) {
  if (err == nullptr || err_len == 0) return;
  std::strncpy(err, what, err_len - 1);
  err[err_len - 1] = '\0';
}

template <typename F>
int guarded(char* err, size_t err_len, F&& body) {
  try {
    body();
    return 0;
  } catch (const c10::Error& e) {
    report(e.what_without_backtrace(), err, err_len);
  } catch (const std::exception& e) {
    report(e.what(), err, err_len);
  } catch (...) {
    report("unknown C++ exception", err, err_len);
  }
  return 1;
}

std::vector<at::Tensor> list(const at::Tensor* const* tensors, size_t n) {
  std::vector<at::Tensor> out;
  out.reserve(n);
  for (size_t i = 0; i < n; ++i) out.push_back(*tensors[i]);
  return out;
}

}  // namespace

extern "C" {

// relu(layer_norm(x) * gamma + beta), differentiable in all three; on
// success *out is a new tensor the caller owns.
int ap_layer_norm_affine_relu(const at::Tensor* x, const at::Tensor* gamma,
                              const at::Tensor* beta, double eps, at::Tensor** out,
                              char* err, size_t err_len) {
  return guarded(err, err_len, [&] {
    const bool fused = x->device().is_cpu() && gamma->device().is_cpu() &&
                       beta->device().is_cpu() && x->scalar_type() == at::kFloat &&
                       gamma->scalar_type() == at::kFloat &&
                       beta->scalar_type() == at::kFloat;
    at::Tensor y = fused ? LayerNormAffineRelu::apply(*x, *gamma, *beta, eps)
                         : reference(*x, *gamma, *beta, eps);
    *out = new at::Tensor(std::move(y));
  });
}

// One Adam step (PyTorch's semantics, no weight decay) on n parameters in
// place, from their gradients and moment estimates; `step` counts this step.
int ap_adam_step(const at::Tensor* const* params, const at::Tensor* const* grads,
                 const at::Tensor* const* exp_avgs, const at::Tensor* const* exp_avg_sqs,
                 size_t n, int64_t step, double lr, double beta1, double beta2, double eps,
                 char* err, size_t err_len) {
  return guarded(err, err_len, [&] {
    if (n == 0) return;
    at::NoGradGuard no_grad;
    const std::vector<at::Tensor> p = list(params, n);
    std::vector<at::Tensor> g;
    g.reserve(n);
    for (size_t i = 0; i < n; ++i) g.push_back(grads[i]->contiguous());
    const std::vector<at::Tensor> m = list(exp_avgs, n);
    const std::vector<at::Tensor> v = list(exp_avg_sqs, n);
    const at::Tensor count =
        at::full({}, static_cast<double>(step), p[0].options().dtype(at::kFloat));
    const std::vector<at::Tensor> steps(n, count);
    at::_fused_adam_(p, g, m, v, {}, steps, lr, beta1, beta2, 0.0, eps, false, false);
  });
}

// targets[i] <- targets[i] + weight * (sources[i] - targets[i]), in place.
int ap_lerp_all(const at::Tensor* const* targets, const at::Tensor* const* sources, size_t n,
                double weight, char* err, size_t err_len) {
  return guarded(err, err_len, [&] {
    if (n == 0) return;
    at::NoGradGuard no_grad;
    at::_foreach_lerp_(list(targets, n), list(sources, n), weight);
  });
}

// DrQ's random shift with given shifts: images [B, C, H, W] (any dtype),
// shifts [B, 2] int64 of (dx, dy) per sample; *out is a new tensor.
int ap_shift_images(const at::Tensor* images, const at::Tensor* shifts, at::Tensor** out,
                    char* err, size_t err_len) {
  return guarded(err, err_len, [&] {
    TORCH_CHECK(images->dim() == 4, "shift_images: images must be [B, C, H, W], got ",
                images->sizes());
    TORCH_CHECK(images->device().is_cpu(), "shift_images: images on ", images->device(),
                ", the kernel runs on the CPU");
    const int64_t b = images->size(0);
    TORCH_CHECK(shifts->dim() == 2 && shifts->size(0) == b && shifts->size(1) == 2,
                "shift_images: shifts must be [", b, ", 2], got ", shifts->sizes());
    const at::Tensor in = images->contiguous();
    const at::Tensor by = shifts->to(at::kLong).contiguous();
    at::Tensor shifted = at::empty_like(in);
    const int64_t c = in.size(1);
    const int64_t h = in.size(2);
    const int64_t w = in.size(3);
    const int64_t element = in.element_size();
    const int64_t plane = h * w * element;
    const auto* src = static_cast<const uint8_t*>(in.const_data_ptr());
    auto* dst = static_cast<uint8_t*>(shifted.data_ptr());
    const int64_t* d = by.const_data_ptr<int64_t>();
    at::parallel_for(0, b * c, 1, [&](int64_t begin, int64_t end) {
      for (int64_t p = begin; p < end; ++p) {
        const int64_t sample = p / c;
        shift_plane(src + p * plane, dst + p * plane, h, w, element, d[2 * sample],
                    d[2 * sample + 1]);
      }
    });
    *out = new at::Tensor(std::move(shifted));
  });
}

}  // extern "C"
