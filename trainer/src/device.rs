//! Where tensors live. CPU builds use the minimal libtorch of `make setup`; GPU machines use
//! the full wheel and the rpath/`--no-as-needed` build script described in docs/libtorch.md,
//! without which `libtorch_cuda.so` is never loaded and CUDA looks absent.

use tch::Device;

/// What the user asked for on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DevicePreference {
    /// CUDA device 0 when libtorch sees one, else the CPU.
    #[default]
    Auto,
    Cpu,
    Cuda(usize),
}

/// A device name that is none of `auto`, `cpu`, `cuda`, `cuda:N`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown device {0:?}: use auto, cpu, cuda or cuda:N")]
pub struct UnknownDevice(pub String);

impl std::str::FromStr for DevicePreference {
    type Err = UnknownDevice;

    fn from_str(s: &str) -> Result<Self, UnknownDevice> {
        match s {
            "auto" => Ok(Self::Auto),
            "cpu" => Ok(Self::Cpu),
            "cuda" => Ok(Self::Cuda(0)),
            _ => s
                .strip_prefix("cuda:")
                .and_then(|i| i.parse().ok())
                .map(Self::Cuda)
                .ok_or_else(|| UnknownDevice(s.to_owned())),
        }
    }
}

/// A device that was asked for and is not there.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "cuda:{index} requested but libtorch sees {count} CUDA device(s); on a GPU machine, build \
     with the full torch wheel and the GPU build script (docs/libtorch.md)"
)]
pub struct DeviceError {
    pub index: usize,
    pub count: usize,
}

/// Resolves a preference to a device, failing when CUDA is asked for and not there.
pub fn select_device(pref: DevicePreference) -> Result<Device, DeviceError> {
    match pref {
        DevicePreference::Auto => Ok(Device::cuda_if_available()),
        DevicePreference::Cpu => Ok(Device::Cpu),
        DevicePreference::Cuda(index) => {
            let count = usize::try_from(tch::Cuda::device_count()).unwrap_or(0);
            if index < count {
                Ok(Device::Cuda(index))
            } else {
                Err(DeviceError { index, count })
            }
        }
    }
}

/// Sets libtorch's intra-op thread count (the default is one per core).
pub fn set_threads(threads: i32) {
    tch::set_num_threads(threads.max(1));
}

/// libtorch's intra-op thread count.
pub fn threads() -> i32 {
    tch::get_num_threads()
}

/// Seeds libtorch's global generator.
pub fn manual_seed(seed: i64) {
    tch::manual_seed(seed);
}
