//! x86-64 microkernel families (AVX2+FMA, AVX-512F).

pub(crate) mod avx2;
pub(crate) mod avx512;

/// `prefetcht1` on every 64-byte line of `data` (SSE: every x86-64 CPU has it, whatever the
/// process's kernel family). A prefetch never faults.
#[inline]
pub(crate) fn prefetch_l2(data: &[f32]) {
    use std::arch::x86_64::{_MM_HINT_T1, _mm_prefetch};
    let p = data.as_ptr() as *const i8;
    for off in (0..std::mem::size_of_val(data)).step_by(64) {
        // SAFETY: `p + off` lies inside `data`; SSE is part of the x86-64 baseline.
        unsafe { _mm_prefetch::<_MM_HINT_T1>(p.add(off)) };
    }
}
