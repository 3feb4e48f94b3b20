//! Block-parallel passes of a second-order-section cascade, for [`super::Butterworth::filtfilt`].
//!
//! Hand-written because a recursive filter is one serial dependency chain per sample: on one
//! record it runs at the latency of that chain, whatever the CPU's width. Splitting the record
//! into chunks gives independent chains, which run side by side in SIMD lanes (4 or 8 lanes:
//! the chunks of every channel filtered together).
//!
//! A pass (forward or backward) over `n` samples is cut into a head of `n mod chunks` samples
//! and `chunks` equal chunks. The chunk first in the pass's direction starts from the pass's
//! own initial state (after the head, which is filtered sample by sample); every other chunk
//! starts from the state reached by filtering, from rest, the `warmup` samples before it (in the
//! pass's direction). That differs from the sequential filter's state by the zero-input
//! response of the state `warmup` samples earlier, `A^warmup · s`, where `A` is the cascade's
//! state matrix and `warmup` is the least length with `‖A^warmup‖∞ ≤ 2⁻⁶⁰`
//! ([`warmup_len`]): a change far below rounding. Every lane does the IEEE operations of
//! [`super::ButterworthState::step`] in the same order (no fused multiply-add), so the result is
//! the same on every instruction set; AVX, when the CPU has it, only makes the lanes wider.

use super::butterworth::{MAX_SECTIONS, SectionCoeffs};

/// State of the cascade in `W` lanes: per section, `[z0, z1]` of every lane.
type LaneState<const W: usize> = [[[f64; W]; 2]; MAX_SECTIONS];

/// Lanes stepped together. Four (one AVX register) already hide most of the recursion's
/// latency; eight measured no faster (the state no longer fits the 16 AVX registers).
const LANES: usize = 4;

/// Largest useful warm-up; a filter needing more is run sequentially (one chunk).
const MAX_WARMUP: usize = 1 << 22;

/// The least `k` with `‖A^k‖∞ ≤ 2⁻⁶⁰` for the cascade's zero-input state matrix `A` (at most
/// [`MAX_WARMUP`]; more, or an unstable cascade: `usize::MAX`).
pub(super) fn warmup_len(coeffs: &[SectionCoeffs]) -> usize {
    const TOL: f64 = 1.0 / (1u64 << 60) as f64;
    let d = 2 * coeffs.len();
    // Column j of A: one zero-input step of the cascade from the j-th unit state.
    let mut a = vec![0.0; d * d];
    for j in 0..d {
        let mut z = [[0.0; 2]; MAX_SECTIONS];
        z[j / 2][j % 2] = 1.0;
        let mut u = 0.0;
        for (c, zs) in coeffs.iter().zip(&mut z) {
            let y = c[0] * u + zs[0];
            zs[0] = c[1] * u - c[3] * y + zs[1];
            zs[1] = c[2] * u - c[4] * y;
            u = y;
        }
        for i in 0..d {
            a[i * d + j] = z[i / 2][i % 2];
        }
    }
    let mul = |p: &[f64], q: &[f64]| -> Vec<f64> {
        let mut out = vec![0.0; d * d];
        for i in 0..d {
            for k in 0..d {
                for j in 0..d {
                    out[i * d + j] += p[i * d + k] * q[k * d + j];
                }
            }
        }
        out
    };
    let norm = |p: &[f64]| -> f64 {
        (0..d)
            .map(|i| p[i * d..(i + 1) * d].iter().map(|v| v.abs()).sum::<f64>())
            .fold(0.0, f64::max)
    };
    // Powers A^(2^i) until one is below the tolerance, then the least k by bisection on the
    // binary digits (the norm of A^k decays, apart from ripples far above the tolerance).
    let mut powers = vec![a];
    while norm(&powers[powers.len() - 1]) > TOL {
        if 1usize << powers.len() > MAX_WARMUP {
            return usize::MAX;
        }
        let last = &powers[powers.len() - 1];
        let sq = mul(last, last);
        if !sq.iter().all(|v| v.is_finite()) {
            return usize::MAX;
        }
        powers.push(sq);
    }
    let mut identity = vec![0.0; d * d];
    for i in 0..d {
        identity[i * d + i] = 1.0;
    }
    let (mut k, mut m) = (0usize, identity);
    for (i, p) in powers.iter().enumerate().rev() {
        let candidate = mul(&m, p);
        if norm(&candidate) > TOL {
            m = candidate;
            k += 1 << i;
        }
    }
    k + 1
}

/// How a pass over `n` samples is cut: `chunks` chunks after a head of `n mod chunks`.
#[derive(Debug, Clone, Copy)]
pub(super) struct Plan {
    pub chunks: usize,
    pub warmup: usize,
}

impl Plan {
    /// Up to four chunks per channel, each at least twice the warm-up (so the warm-ups cost at
    /// most half the work). Depends only on `n` and the filter, not on the channel count, so a
    /// channel filters identically alone or with others.
    pub fn new(n: usize, warmup: usize) -> Self {
        let chunks = if warmup == usize::MAX {
            1
        } else {
            (n / (2 * warmup).max(1)).clamp(1, 4)
        };
        Self { chunks, warmup }
    }
}

/// One zero-input-or-not step of `S` sections in `W` lanes: exactly the scalar step's
/// operations, lane by lane.
#[inline(always)]
fn step<const S: usize, const W: usize>(
    c: &[SectionCoeffs; S],
    z: &mut [[[f64; W]; 2]; S],
    u: &mut [f64; W],
) {
    for s in 0..S {
        let [b0, b1, b2, a1, a2] = c[s];
        let [z0, z1] = &mut z[s];
        for l in 0..W {
            let x = u[l];
            let y = b0 * x + z0[l];
            z0[l] = b1 * x - a1 * y + z1[l];
            z1[l] = b2 * x - a2 * y;
            u[l] = y;
        }
    }
}

/// Filter every lane's slice in place (all the same length), backwards if `reverse`.
#[inline(always)]
fn run_kernel<const S: usize, const W: usize>(
    c: &[SectionCoeffs; S],
    zs: &mut [[[f64; W]; 2]; S],
    lanes: &mut [&mut [f64]; W],
    reverse: bool,
) {
    // Local copies, so that the state and the coefficients live in registers.
    let (c, mut zl) = (*c, *zs);
    let (c, z) = (&c, &mut zl);
    let len = lanes[0].len();
    for i in 0..len {
        let k = if reverse { len - 1 - i } else { i };
        let mut u: [f64; W] = std::array::from_fn(|l| lanes[l][k]);
        step(c, z, &mut u);
        for l in 0..W {
            lanes[l][k] = u[l];
        }
    }
    *zs = zl;
}

/// Filter every lane's input (all the same length) for its final state only.
#[inline(always)]
fn warm_kernel<const S: usize, const W: usize>(
    c: &[SectionCoeffs; S],
    zs: &mut [[[f64; W]; 2]; S],
    inputs: &[&[f64]; W],
    reverse: bool,
) {
    let (c, mut zl) = (*c, *zs);
    let len = inputs[0].len();
    for i in 0..len {
        let k = if reverse { len - 1 - i } else { i };
        let mut u: [f64; W] = std::array::from_fn(|l| inputs[l][k]);
        step(&c, &mut zl, &mut u);
    }
    *zs = zl;
}

/// The lanes' work: a main run in place or a warm-up from the inputs.
enum Work<'a, 'b, const W: usize> {
    Run(&'a mut [&'b mut [f64]; W]),
    Warm(&'a [&'b [f64]; W]),
}

#[inline(always)]
fn kernel<const S: usize, const W: usize>(
    coeffs: &[SectionCoeffs],
    state: &mut LaneState<W>,
    work: Work<'_, '_, W>,
    reverse: bool,
) {
    let Ok(c) = <&[SectionCoeffs; S]>::try_from(&coeffs[..S]) else {
        unreachable!("S sections")
    };
    let Ok(z) = <&mut [[[f64; W]; 2]; S]>::try_from(&mut state[..S]) else {
        unreachable!("S sections")
    };
    match work {
        Work::Run(lanes) => run_kernel(c, z, lanes, reverse),
        Work::Warm(inputs) => warm_kernel(c, z, inputs, reverse),
    }
}

/// [`kernel`] compiled with AVX enabled (256-bit lanes); the same operations as without.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
fn kernel_avx<const S: usize, const W: usize>(
    coeffs: &[SectionCoeffs],
    state: &mut LaneState<W>,
    work: Work<'_, '_, W>,
    reverse: bool,
) {
    kernel::<S, W>(coeffs, state, work, reverse);
}

fn dispatch_isa<const S: usize, const W: usize>(
    coeffs: &[SectionCoeffs],
    state: &mut LaneState<W>,
    work: Work<'_, '_, W>,
    reverse: bool,
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        // SAFETY: `kernel_avx` only needs AVX, which the running CPU has (checked just above).
        #[allow(unsafe_code)]
        unsafe {
            kernel_avx::<S, W>(coeffs, state, work, reverse);
        }
        return;
    }
    kernel::<S, W>(coeffs, state, work, reverse);
}

/// The kernel for `coeffs.len()` sections (1..=[`MAX_SECTIONS`]), state held in registers.
fn dispatch<const W: usize>(
    coeffs: &[SectionCoeffs],
    state: &mut LaneState<W>,
    work: Work<'_, '_, W>,
    reverse: bool,
) {
    match coeffs.len() {
        1 => dispatch_isa::<1, W>(coeffs, state, work, reverse),
        2 => dispatch_isa::<2, W>(coeffs, state, work, reverse),
        3 => dispatch_isa::<3, W>(coeffs, state, work, reverse),
        4 => dispatch_isa::<4, W>(coeffs, state, work, reverse),
        5 => dispatch_isa::<5, W>(coeffs, state, work, reverse),
        6 => dispatch_isa::<6, W>(coeffs, state, work, reverse),
        s => unreachable!("{s} sections"),
    }
}

/// The per-section scalar state `[z0, z1]` of a cascade.
pub(super) type State = [[f64; 2]; MAX_SECTIONS];

fn scalar_step(coeffs: &[SectionCoeffs], z: &mut State, x: f64) -> f64 {
    let mut u = x;
    for (c, zs) in coeffs.iter().zip(z.iter_mut()) {
        let y = c[0] * u + zs[0];
        zs[0] = c[1] * u - c[3] * y + zs[1];
        zs[1] = c[2] * u - c[4] * y;
        u = y;
    }
    u
}

/// One pass of the cascade `coeffs` over each of `signals` (equal lengths, at least one
/// sample) in place, from initial states `init` (one per signal), forwards or backwards.
pub(super) fn pass(
    coeffs: &[SectionCoeffs],
    plan: Plan,
    signals: &mut [&mut [f64]],
    init: &[State],
    reverse: bool,
) {
    let n = signals[0].len();
    let chunks = plan.chunks;
    let l = n / chunks;
    let head = n - chunks * l;
    let warmup = if chunks > 1 { plan.warmup } else { 0 };
    // Start state of every task (signal, chunk), in task order.
    let mut starts: Vec<State> = Vec::with_capacity(signals.len() * chunks);
    // Warm-ups of the chunks that do not come first in the pass's direction.
    let first = if reverse { chunks - 1 } else { 0 };
    {
        let shared: Vec<&[f64]> = signals.iter().map(|s| &**s).collect();
        let inputs: Vec<&[f64]> = (0..shared.len() * chunks)
            .map(|t| {
                let (sig, c) = (shared[t / chunks], t % chunks);
                let start = head + c * l;
                if c == first || warmup == 0 {
                    &sig[start..start + warmup]
                } else if reverse {
                    &sig[start + l..start + l + warmup]
                } else {
                    &sig[start - warmup..start]
                }
            })
            .collect();
        for batch in inputs.chunks(LANES) {
            starts.extend(warm_batch(coeffs, batch, reverse));
        }
    }
    // The first chunk's state: the initial state (after the head, going forwards).
    for (i, sig) in signals.iter_mut().enumerate() {
        let mut z = init[i];
        if !reverse {
            for v in sig[..head].iter_mut() {
                *v = scalar_step(coeffs, &mut z, *v);
            }
        }
        starts[i * chunks + first] = z;
    }
    let mut tasks: Vec<&mut [f64]> = Vec::with_capacity(signals.len() * chunks);
    for sig in signals.iter_mut() {
        tasks.extend(sig[head..].chunks_exact_mut(l));
    }
    let mut finals: Vec<State> = Vec::with_capacity(tasks.len());
    let mut start_iter = starts.into_iter();
    let mut rest = &mut tasks[..];
    while !rest.is_empty() {
        let take = rest.len().min(LANES);
        let (batch, tail) = rest.split_at_mut(take);
        let batch_starts: Vec<State> = start_iter.by_ref().take(take).collect();
        finals.extend(run_batch(coeffs, batch, &batch_starts, reverse));
        rest = tail;
    }
    if reverse {
        for (i, sig) in signals.iter_mut().enumerate() {
            let mut z = finals[i * chunks];
            for v in sig[..head].iter_mut().rev() {
                *v = scalar_step(coeffs, &mut z, *v);
            }
        }
    }
}

fn to_lanes<const W: usize>(states: &[State]) -> LaneState<W> {
    let mut z = [[[0.0; W]; 2]; MAX_SECTIONS];
    for (l, s) in states.iter().enumerate() {
        for sec in 0..MAX_SECTIONS {
            z[sec][0][l] = s[sec][0];
            z[sec][1][l] = s[sec][1];
        }
    }
    z
}

fn from_lanes<const W: usize>(z: &LaneState<W>, count: usize) -> Vec<State> {
    (0..count)
        .map(|l| std::array::from_fn(|sec| [z[sec][0][l], z[sec][1][l]]))
        .collect()
}

/// The final states of warm-ups from rest over `inputs` (equal lengths, at most 8 lanes).
fn warm_batch(coeffs: &[SectionCoeffs], inputs: &[&[f64]], reverse: bool) -> Vec<State> {
    fn go<const W: usize>(
        coeffs: &[SectionCoeffs],
        inputs: &[&[f64]],
        reverse: bool,
    ) -> Vec<State> {
        let lanes: [&[f64]; W] = std::array::from_fn(|l| inputs[l.min(inputs.len() - 1)]);
        let mut z = [[[0.0; W]; 2]; MAX_SECTIONS];
        dispatch(coeffs, &mut z, Work::Warm(&lanes), reverse);
        from_lanes(&z, inputs.len())
    }
    if inputs[0].is_empty() {
        return vec![[[0.0; 2]; MAX_SECTIONS]; inputs.len()];
    }
    if inputs.len() <= 4 {
        go::<4>(coeffs, inputs, reverse)
    } else {
        go::<8>(coeffs, inputs, reverse)
    }
}

/// Filter `tasks` (equal lengths, at most 8) in place from `starts`; their final states.
fn run_batch(
    coeffs: &[SectionCoeffs],
    tasks: &mut [&mut [f64]],
    starts: &[State],
    reverse: bool,
) -> Vec<State> {
    fn go<const W: usize>(
        coeffs: &[SectionCoeffs],
        tasks: &mut [&mut [f64]],
        starts: &[State],
        reverse: bool,
    ) -> Vec<State> {
        let count = tasks.len();
        let len = tasks[0].len();
        // Unused lanes filter zeros.
        let mut spare = vec![0.0; (W - count) * len];
        let mut spare_iter = spare.chunks_exact_mut(len.max(1));
        let mut task_iter = tasks.iter_mut();
        let mut lanes: [&mut [f64]; W] = std::array::from_fn(|_| match task_iter.next() {
            Some(t) => &mut **t,
            None => spare_iter.next().unwrap_or_default(),
        });
        let mut z = to_lanes::<W>(starts);
        dispatch(coeffs, &mut z, Work::Run(&mut lanes), reverse);
        from_lanes(&z, count)
    }
    if tasks.len() <= 4 {
        go::<4>(coeffs, tasks, starts, reverse)
    } else {
        go::<8>(coeffs, tasks, starts, reverse)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn avx_lanes_equal_the_portable_lanes_bit_for_bit() {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx") {
            let c: Vec<SectionCoeffs> = vec![
                [0.1, 0.1, 0.0, -0.8, 0.0],
                [0.01, 0.02, 0.01, -1.9, 0.91],
                [0.02, 0.04, 0.02, -1.7, 0.78],
            ];
            let data: Vec<Vec<f64>> = (0..4)
                .map(|l| {
                    (0..1001)
                        .map(|i| ((i * (l + 3)) % 17) as f64 - 8.0)
                        .collect()
                })
                .collect();
            for reverse in [false, true] {
                let (mut a, mut b) = (data.clone(), data.clone());
                let (mut za, mut zb) =
                    ([[[0.5; 4]; 2]; MAX_SECTIONS], [[[0.5; 4]; 2]; MAX_SECTIONS]);
                let mut la: [&mut [f64]; 4] = {
                    let mut it = a.iter_mut();
                    std::array::from_fn(|_| it.next().map(|v| &mut v[..]).unwrap_or_default())
                };
                let mut lb: [&mut [f64]; 4] = {
                    let mut it = b.iter_mut();
                    std::array::from_fn(|_| it.next().map(|v| &mut v[..]).unwrap_or_default())
                };
                kernel::<3, 4>(&c, &mut za, Work::Run(&mut la), reverse);
                // SAFETY: AVX is present (checked above).
                #[allow(unsafe_code)]
                unsafe {
                    kernel_avx::<3, 4>(&c, &mut zb, Work::Run(&mut lb), reverse);
                }
                assert_eq!(a, b);
                assert_eq!(za, zb);
            }
        }
    }
}
