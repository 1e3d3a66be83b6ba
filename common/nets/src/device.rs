//! Which device torch computes on. The binaries do not link `libtorch_cuda`: loading it (and the
//! CUDA libraries it pulls in) adds about 270 MB of resident memory to every process, while
//! libtorch's CPU part alone is about 125 MB — and actors compute on the CPU. Processes that may
//! use a GPU (the learner) load it at run time with [`load_cuda`] before asking torch for a
//! device ([`best_device`]); the library is found through the binary's rpath. Every thread that
//! runs torch work calls [`flush_denormals`] first. [`supported_precision`] says whether bf16
//! arithmetic is worth running here.

use pickfleet_config::Precision;
use std::ffi::CStr;

const LIBTORCH_CUDA: &CStr = c"libtorch_cuda.so";

/// Loads `libtorch_cuda.so` into the process (once; later calls are cheap), so that torch sees
/// CUDA devices. Errs with the loader's message when the library is missing (a CPU-only
/// libtorch) or cannot be loaded.
pub fn load_cuda() -> Result<(), String> {
    // SAFETY: dlopen/dlerror with a NUL-terminated name; the handle is kept for the process's
    // lifetime (never dlclose'd), as torch's registrations in the library require.
    unsafe {
        let handle = libc::dlopen(LIBTORCH_CUDA.as_ptr(), libc::RTLD_NOW | libc::RTLD_GLOBAL);
        if handle.is_null() {
            let message = libc::dlerror();
            return Err(if message.is_null() {
                "libtorch_cuda.so could not be loaded".to_string()
            } else {
                CStr::from_ptr(message).to_string_lossy().into_owned()
            });
        }
    }
    Ok(())
}

/// The first CUDA device when libtorch's CUDA part loads and a GPU is there, else the CPU.
pub fn best_device() -> tch::Device {
    match load_cuda() {
        Ok(()) => {
            let device = tch::Device::cuda_if_available();
            tracing::info!("CUDA support loaded; {} GPU(s)", tch::Cuda::device_count());
            device
        }
        Err(reason) => {
            tracing::info!("no CUDA support ({reason}): computing on the CPU");
            tch::Device::Cpu
        }
    }
}

/// Makes this thread's SSE unit treat denormal floats as zero (flush-to-zero and
/// denormals-are-zero, what `torch.set_flush_denormal(True)` does). Training drives Adam's
/// second moments and some gradients into the denormal range, where every float operation takes
/// a slow path (CODs training ran 8.7x slower). Torch's own worker threads keep their flags: with
/// one torch thread all work runs on the calling thread.
pub fn flush_denormals() {
    #[cfg(target_arch = "x86_64")]
    #[allow(deprecated)]
    // SAFETY: sets only the FTZ (bit 15) and DAZ (bit 6) flags of this thread's MXCSR, which
    // every x86-64 CPU has; no memory is touched.
    unsafe {
        use std::arch::x86_64::{_mm_getcsr, _mm_setcsr};
        _mm_setcsr(_mm_getcsr() | 0x8040);
    }
}

/// CPU flags that make bf16 convolutions fast (oneDNN uses AMX tiles or AVX-512 BF16 dot
/// products); without them libtorch emulates bf16 and runs slower than f32.
const BF16_FLAGS: [&str; 2] = ["amx_bf16", "avx512_bf16"];

/// The bf16 flags `cpuinfo` (the text of /proc/cpuinfo) lists on its `flags` lines.
pub fn bf16_flags(cpuinfo: &str) -> Vec<&'static str> {
    let flags: std::collections::HashSet<&str> = cpuinfo
        .lines()
        .filter(|l| l.starts_with("flags"))
        .flat_map(|l| l.split(':').nth(1).unwrap_or("").split_whitespace())
        .collect();
    BF16_FLAGS.into_iter().filter(|f| flags.contains(f)).collect()
}

/// The precision to run at when `requested` on `device`: bf16 on a GPU, or on a CPU whose
/// /proc/cpuinfo lists `amx_bf16` or `avx512_bf16`; else f32, saying so in the log (`who`
/// names the process part, e.g. "learner").
pub fn supported_precision(requested: Precision, device: tch::Device, who: &str) -> Precision {
    if requested == Precision::F32 || device.is_cuda() {
        return requested;
    }
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let flags = bf16_flags(&cpuinfo);
    let cap = onednn_isa_cap();
    if let Some(cap) = cap.as_deref().filter(|c| !cap_allows_bf16(c)) {
        tracing::warn!(
            "{who}: precision bf16 requested, but ONEDNN_MAX_CPU_ISA={cap} caps oneDNN below its \
             bf16 kernels (as on a CPU without them): computing in f32"
        );
        return Precision::F32;
    }
    if flags.is_empty() {
        tracing::warn!(
            "{who}: precision bf16 requested, but this CPU has neither amx_bf16 nor avx512_bf16 \
             (/proc/cpuinfo): computing in f32"
        );
        Precision::F32
    } else {
        tracing::info!("{who}: computing in bf16 ({} found)", flags.join(", "));
        Precision::Bf16
    }
}

/// oneDNN's ISA cap, `ONEDNN_MAX_CPU_ISA` (or its older name `DNNL_MAX_CPU_ISA`), when set:
/// oneDNN then runs the kernels of that ISA at most, as on a CPU that has no more (the tests use
/// it to run an AVX2 CPU's kernels on an AVX-512 one).
pub fn onednn_isa_cap() -> Option<String> {
    ["ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA"]
        .into_iter()
        .find_map(|name| std::env::var(name).ok())
        .map(|v| v.trim().to_ascii_uppercase())
        .filter(|v| !v.is_empty())
}

/// Whether oneDNN capped at `cap` (a value of `ONEDNN_MAX_CPU_ISA`) still has its native bf16
/// kernels: AVX-512 BF16 or above (FP16, AVX10, AMX), or no cap (`ALL`).
pub fn cap_allows_bf16(cap: &str) -> bool {
    let cap = cap.to_ascii_uppercase();
    cap == "ALL"
        || cap.contains("BF16")
        || cap.contains("AMX")
        || cap.starts_with("AVX10")
        || cap == "AVX512_CORE_FP16"
}

#[cfg(test)]
mod tests {
    use super::flush_denormals;

    #[test]
    fn an_isa_cap_below_avx512_bf16_rules_bf16_out() {
        for cap in ["AVX2", "avx", "SSE41", "AVX512_CORE", "AVX512_CORE_VNNI", "AVX2_VNNI"] {
            assert!(!super::cap_allows_bf16(cap), "{cap}");
        }
        for cap in ["ALL", "AVX512_CORE_BF16", "avx512_core_amx", "AVX10_1_512_AMX_FP16"] {
            assert!(super::cap_allows_bf16(cap), "{cap}");
        }
    }

    #[test]
    fn bf16_flags_are_read_from_the_flags_lines() {
        let info = "processor\t: 0\nflags\t\t: fpu avx512f avx512_bf16 amx_tile amx_bf16\n\
                    bugs\t\t: amx_bf16_fake\n";
        assert_eq!(super::bf16_flags(info), vec!["amx_bf16", "avx512_bf16"]);
        assert!(super::bf16_flags("flags\t: fpu sse avx2\n").is_empty());
        assert!(super::bf16_flags("").is_empty());
        let f32 = pickfleet_config::Precision::F32;
        assert_eq!(super::supported_precision(f32, tch::Device::Cpu, "test"), f32);
    }

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn flushed_denormals_become_zero_in_rust_and_torch() {
        let tiny = std::hint::black_box(f32::MIN_POSITIVE);
        assert!(tiny * std::hint::black_box(0.5) > 0.0, "denormals exist before");
        flush_denormals();
        assert_eq!(tiny * std::hint::black_box(0.5), 0.0);
        let t = tch::Tensor::from_slice(&[tiny]) * 0.5;
        assert_eq!(t.double_value(&[0]), 0.0);
    }

    #[test]
    fn the_wheels_libtorch_cuda_loads_at_run_time() {
        // The torch wheel of ops/scripts/setup-torch.sh is the CUDA build: its libtorch_cuda
        // is found through the rpath and loads on a machine without a GPU too.
        super::load_cuda().expect("libtorch_cuda.so loads");
        super::load_cuda().expect("a second load is harmless");
        let device = super::best_device();
        assert_eq!(device.is_cuda(), tch::Cuda::is_available());
    }
}
