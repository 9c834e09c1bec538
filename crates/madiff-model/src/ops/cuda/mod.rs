//! CUDA versions of the fused kernels (feature `cuda`): the same formulas as the CPU kernels,
//! in f32, written in `kernels/*.cu`, compiled to PTX by `build.rs` and loaded through candle's
//! [`CudaDevice::get_or_load_custom_func`] (one PTX module per kernel file, cached per device).
//!
//! Forward passes are the ops' `cuda_fwd`; backward passes take the saved tensors, so each
//! op's `bwd` dispatches here when its inputs live on a CUDA device. All reductions run in a
//! fixed order (no atomics): a run is deterministic, as on the CPU.

/// Launches `$kernel` of `$module` on `$dev`'s stream with launch config `$cfg` and the
/// arguments in order (device views/slices by reference, scalars as references to locals).
/// Expands to an `unsafe` launch: callers state, in a `SAFETY` comment, that the arguments
/// match the kernel's C signature and that every buffer holds the elements it indexes.
macro_rules! launch {
    ($dev:expr, $module:expr, $kernel:expr, $cfg:expr, [$($arg:expr),* $(,)?]) => {{
        use candle_core::cuda_backend::cudarc::driver::PushKernelArg as _;
        use candle_core::cuda_backend::WrapErr as _;
        let module: $crate::ops::cuda::Module = $module;
        let func = $dev.get_or_load_custom_func($kernel, module.name, module.ptx)?;
        let mut builder = func.builder();
        $( builder.arg($arg); )*
        #[allow(unused_unsafe)]
        let launched = unsafe { builder.launch($cfg) };
        launched.w()?;
    }};
}

pub(crate) mod adamw;
pub(crate) mod conv;
pub(crate) mod gate;
pub(crate) mod norm;
pub(crate) mod scan;

use candle_core::cuda_backend::cudarc::driver::{CudaSlice, CudaView, LaunchConfig};
use candle_core::op::BackpropOp;
use candle_core::{bail, CudaDevice, CudaStorage, Layout, Result, Shape, Storage, Tensor};

/// One kernel file's PTX, with the module name candle caches it under.
#[derive(Clone, Copy)]
pub(crate) struct Module {
    name: &'static str,
    ptx: &'static str,
}

/// The PTX modules built from `kernels/*.cu`.
pub(crate) mod modules {
    use super::Module;
    /// kernels/scan.cu
    pub(crate) const SCAN: Module =
        Module { name: "madiff_scan", ptx: include_str!(concat!(env!("OUT_DIR"), "/scan.ptx")) };
    /// kernels/conv.cu
    pub(crate) const CONV: Module =
        Module { name: "madiff_conv", ptx: include_str!(concat!(env!("OUT_DIR"), "/conv.ptx")) };
    /// kernels/gate.cu
    pub(crate) const GATE: Module =
        Module { name: "madiff_gate", ptx: include_str!(concat!(env!("OUT_DIR"), "/gate.ptx")) };
    /// kernels/norm.cu
    pub(crate) const NORM: Module =
        Module { name: "madiff_norm", ptx: include_str!(concat!(env!("OUT_DIR"), "/norm.ptx")) };
    /// kernels/adamw.cu
    pub(crate) const ADAMW: Module =
        Module { name: "madiff_adamw", ptx: include_str!(concat!(env!("OUT_DIR"), "/adamw.ptx")) };
}

/// Threads per block of the element-wise (grid-stride) kernels.
const THREADS: u32 = 256;

/// A grid-stride launch over `n` elements.
pub(crate) fn elementwise(n: usize) -> LaunchConfig {
    let blocks = n.div_ceil(THREADS as usize).clamp(1, 1 << 20) as u32;
    LaunchConfig { grid_dim: (blocks, 1, 1), block_dim: (THREADS, 1, 1), shared_mem_bytes: 0 }
}

/// A size as the kernels' `int`, or an error if it does not fit.
pub(crate) fn int(v: usize, what: &str) -> Result<i32> {
    i32::try_from(v)
        .map_err(|_| candle_core::Error::Msg(format!("{what}: size {v} exceeds the CUDA kernels' i32 range")))
}

/// A size as the kernels' `unsigned int`, or an error if it does not fit.
pub(crate) fn uint(v: usize, what: &str) -> Result<u32> {
    u32::try_from(v)
        .map_err(|_| candle_core::Error::Msg(format!("{what}: size {v} exceeds the CUDA kernels' u32 range")))
}

/// The f32 data of a contiguous CUDA storage, as a view of exactly the layout's elements.
pub(crate) fn view<'a>(s: &'a CudaStorage, l: &Layout, what: &str) -> Result<CudaView<'a, f32>> {
    let slice = match s.as_cuda_slice::<f32>() {
        Ok(sl) => sl,
        Err(_) => bail!("{what}: expected an f32 tensor"),
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(slice.slice(a..b)),
        None => bail!("{what}: expected a contiguous tensor"),
    }
}

/// Runs `f` on the f32 data and device of `t` (made contiguous first), which must be on CUDA.
pub(crate) fn with_cuda<R>(
    t: &Tensor,
    what: &str,
    f: impl FnOnce(&CudaView<'_, f32>, &CudaDevice) -> Result<R>,
) -> Result<R> {
    let t = t.contiguous()?;
    let (st, l) = t.storage_and_layout();
    match &*st {
        Storage::Cuda(c) => f(&view(c, l, what)?, &c.device),
        _ => bail!("{what}: expected a CUDA tensor"),
    }
}

/// `n` zeroed f32 on `dev`.
pub(crate) fn zeros(dev: &CudaDevice, n: usize) -> Result<CudaSlice<f32>> {
    dev.alloc_zeros::<f32>(n)
}

/// Wraps a device buffer as a storage of `dev`.
pub(crate) fn storage(slice: CudaSlice<f32>, dev: &CudaDevice) -> CudaStorage {
    CudaStorage::wrap_cuda_slice(slice, dev.clone())
}

/// Wraps a device buffer as a (gradient, untracked) tensor of `shape`.
pub(crate) fn tensor(slice: CudaSlice<f32>, dev: &CudaDevice, shape: impl Into<Shape>) -> Tensor {
    Tensor::from_storage(Storage::Cuda(storage(slice, dev)), shape, BackpropOp::none(), false)
}
