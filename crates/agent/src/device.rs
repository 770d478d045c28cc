//! Device selection (`run.device`) and thread setup.

use tch::Device;

use crate::error::{AgentError, Result};

/// Parses `cpu`, `cuda` or `cuda:N`; a CUDA device that is not there is an error, not a
/// silent fall-back to the CPU.
pub fn parse_device(spec: &str) -> Result<Device> {
    let err = |message: String| AgentError::Device {
        spec: spec.to_owned(),
        message,
    };
    let index = match spec {
        "cpu" => return Ok(Device::Cpu),
        "cuda" => 0,
        other => match other.strip_prefix("cuda:").map(str::parse::<usize>) {
            Some(Ok(n)) => n,
            _ => return Err(err("expected \"cpu\", \"cuda\" or \"cuda:N\"".into())),
        },
    };
    if !tch::Cuda::is_available() {
        return Err(err(
            "CUDA is not available to libtorch on this machine (use \"cpu\")".into(),
        ));
    }
    let count = tch::Cuda::device_count() as usize;
    if index >= count {
        return Err(err(format!("there are only {count} CUDA device(s)")));
    }
    Ok(Device::Cuda(index))
}

/// Sets libtorch's intra-op threads; `0` means one per available core.
pub fn set_threads(threads: usize) {
    let n = if threads == 0 {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    } else {
        threads
    };
    tch::set_num_threads(n as i32);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn device_specs_parse_or_explain() {
        assert_eq!(parse_device("cpu").unwrap(), Device::Cpu);
        let err = parse_device("gpu").unwrap_err().to_string();
        assert!(err.contains("expected"), "{err}");
        if !tch::Cuda::is_available() {
            let err = parse_device("cuda").unwrap_err().to_string();
            assert!(err.contains("not available"), "{err}");
        } else {
            assert_eq!(parse_device("cuda").unwrap(), Device::Cuda(0));
        }
    }
}
