//! Flush-to-zero for the training threads.
//!
//! Adam's second moments decay geometrically (β2 = 0.999) towards zero for parameters whose
//! gradient is zero (dead ReLUs, the authors' critic) and end up as denormals, whose
//! arithmetic is 10-100x slower on x86. On x86_64 we set the MXCSR FTZ (bit 15) and DAZ
//! (bit 6) bits: results and inputs below f32::MIN_POSITIVE become 0. MXCSR is per thread:
//! call [`enable_flush_to_zero`] at the start of every training/worker thread. On other
//! architectures the call does nothing and the optimizer flushes its moments explicitly.
//!
//! FTZ changes results only for values below 1.2e-38 (f32) / 2.2e-308 (f64): the gradient
//! checks, which run with and without it, are unaffected.

// MXCSR is only reachable through `ldmxcsr`/`stmxcsr` inline assembly.
#![allow(unsafe_code)]

/// MXCSR bits: FTZ (flush results) | DAZ (treat denormal inputs as zero).
#[cfg(target_arch = "x86_64")]
const FTZ_DAZ: u32 = (1 << 15) | (1 << 6);

/// Sets flush-to-zero and denormals-are-zero for the calling thread (x86_64; no-op
/// elsewhere). Returns whether the mode is now active.
pub fn enable_flush_to_zero() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        let csr = read_mxcsr() | FTZ_DAZ;
        // SAFETY: ldmxcsr only changes this thread's SSE rounding/denormal control bits;
        // FTZ/DAZ are valid on every x86_64 CPU (SSE2 and SSE3-era DAZ are baseline) and no
        // exception mask bits are touched.
        unsafe { core::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack, readonly)) };
        flush_to_zero_enabled()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether FTZ and DAZ are set on the calling thread.
pub fn flush_to_zero_enabled() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        read_mxcsr() & FTZ_DAZ == FTZ_DAZ
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(target_arch = "x86_64")]
fn read_mxcsr() -> u32 {
    let mut csr: u32 = 0;
    // SAFETY: stmxcsr writes the 32-bit control register to the given valid, aligned
    // location and has no other effect.
    unsafe { core::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack)) };
    csr
}
