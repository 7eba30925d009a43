//! Choosing the libtorch device from `--gpu N` / `--cpu`.

/// Why the requested device cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DeviceSelectError {
    /// `--gpu` on a machine where libtorch finds no CUDA.
    #[error(
        "--gpu {requested}: CUDA was not found on this machine (libtorch sees no CUDA device); run with --cpu"
    )]
    NoCuda {
        /// The requested device index.
        requested: usize,
    },
    /// `--gpu N` past the number of devices.
    #[error("--gpu {requested}: this machine has {available} CUDA device(s), numbered from 0")]
    NoSuchGpu {
        /// The requested device index.
        requested: usize,
        /// How many devices libtorch sees.
        available: usize,
    },
}

/// The device for `--gpu N` (Some) or `--cpu` (None).
pub fn select_device(gpu: Option<usize>) -> Result<tch::Device, DeviceSelectError> {
    let Some(requested) = gpu else {
        return Ok(tch::Device::Cpu);
    };
    if !tch::Cuda::is_available() {
        return Err(DeviceSelectError::NoCuda { requested });
    }
    let available = tch::Cuda::device_count().max(0) as usize;
    if requested >= available {
        return Err(DeviceSelectError::NoSuchGpu {
            requested,
            available,
        });
    }
    Ok(tch::Device::Cuda(requested))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_is_always_available() {
        assert_eq!(select_device(None), Ok(tch::Device::Cpu));
    }

    #[test]
    fn gpu_without_cuda_says_so_and_suggests_cpu() {
        if tch::Cuda::is_available() {
            // On a GPU machine the index check is what can fail.
            let err = select_device(Some(1000)).expect_err("no such gpu");
            assert!(err.to_string().contains("--gpu 1000"));
            return;
        }
        let err = select_device(Some(0)).expect_err("no CUDA here");
        let msg = err.to_string();
        assert!(msg.contains("CUDA was not found"), "{msg}");
        assert!(msg.contains("--cpu"), "{msg}");
    }
}
