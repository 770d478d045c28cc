//! Copying tensors to host memory as flat `f32` vectors.

use tch::{Device, Tensor};

use crate::error::Result;

/// The values of `t`, row-major, on the CPU.
pub(crate) fn to_vec(t: &Tensor) -> Result<Vec<f32>> {
    Ok(Vec::<f32>::try_from(
        t.to_device(Device::Cpu).contiguous().view([-1]),
    )?)
}
