//! Counter-based random numbers: value `i` of stream `seed` is a pure function of both, so
//! dropout masks can be regenerated in backward instead of stored, and any order of
//! evaluation (or thread split) gives the same numbers.

#[inline]
fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[inline]
pub(crate) fn bits(seed: u64, i: u64) -> u64 {
    Stream::new(seed).bits(i)
}

/// One seed's stream with the seed already mixed, for loops over many indices.
#[derive(Clone, Copy)]
pub(crate) struct Stream(u64);

impl Stream {
    #[inline]
    pub(crate) fn new(seed: u64) -> Stream {
        Stream(splitmix64(seed))
    }

    /// Same values as [`bits`]`(seed, i)`.
    #[inline]
    pub(crate) fn bits(self, i: u64) -> u64 {
        splitmix64(self.0 ^ i.wrapping_mul(0xD1B5_4A32_D192_ED03))
    }

    /// Same values as [`uniform01`]`(seed, i)`.
    #[inline]
    pub(crate) fn uniform01(self, i: u64) -> f32 {
        (self.bits(i) >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
    }
}

/// Uniform in `[0, 1)` with 24 random bits (exactly representable in f32).
#[inline]
pub(crate) fn uniform01(seed: u64, i: u64) -> f32 {
    Stream::new(seed).uniform01(i)
}

/// Standard normal via Box-Muller on two 53-bit uniforms.
pub(crate) fn normal(seed: u64, i: u64) -> f32 {
    let b = bits(seed, i);
    let u1 = ((b >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    let u2 = ((bits(seed ^ 0x5851_F42D_4C95_7F2D, i) >> 11) as f64) / (1u64 << 53) as f64;
    ((-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()) as f32
}

/// The dropout mask of one dropout site: value `i` is kept when a 32-bit hash of `(seed, i)`
/// is at least `p * 2^32`, so the keep probability is `1 - p` to within `2^-33`.
///
/// A pure function of `(seed, i)` like [`Stream`], but one 32-bit multiply-xorshift hash per
/// value instead of a 64-bit SplitMix: it vectorises eight values to an AVX2 register, where
/// the 64-bit multiplies of SplitMix have no vector instruction. Dropout regenerates its mask
/// in backward, so this runs twice per masked value and step.
/// Odd multiplier spreading the low half of the index before the hash's rounds.
const LO_SPREAD: u32 = 0x9E37_79B1;

#[derive(Clone, Copy, Debug)]
pub(crate) struct DropMask {
    key: u32,
    key_hi: u32,
    threshold: u32,
    scale: f32,
}

impl DropMask {
    /// The mask of drop probability `p` in `[0, 1)` and stream `seed`; survivors are scaled
    /// by `1 / (1 - p)`.
    pub(crate) fn new(seed: u64, p: f32) -> DropMask {
        let k = splitmix64(seed);
        DropMask {
            key: k as u32,
            key_hi: (k >> 32) as u32 | 1,
            threshold: (p as f64 * 4_294_967_296.0).round().min(u32::MAX as f64) as u32,
            scale: 1.0 / (1.0 - p),
        }
    }

    #[cfg(test)]
    fn hash(&self, lo: u32, hi_term: u32) -> u32 {
        self.hash_spread(lo.wrapping_mul(LO_SPREAD), hi_term)
    }

    /// [`Self::hash`] of `lo` given `lo * LO_SPREAD` (wrapping): loops over consecutive
    /// indices step that product by adding `LO_SPREAD`, one vector multiply less per eight
    /// values (32-bit vector multiplies are slow on some x86 cores), same bits.
    #[inline(always)]
    fn hash_spread(&self, lo_spread: u32, hi_term: u32) -> u32 {
        // lowbias32 (Wellons' hash-prospector): a bijection of u32 with full avalanche.
        let mut x = lo_spread ^ self.key ^ hi_term;
        x ^= x >> 16;
        x = x.wrapping_mul(0x7FEB_352D);
        x ^= x >> 15;
        x = x.wrapping_mul(0x846C_A68B);
        x ^ (x >> 16)
    }

    #[inline]
    fn hi_term(&self, i: usize) -> u32 {
        ((i as u64 >> 32) as u32).wrapping_mul(self.key_hi)
    }

    /// Whether value `i` is kept.
    #[cfg(test)]
    pub(crate) fn keep(&self, i: usize) -> bool {
        self.hash(i as u32, self.hi_term(i)) >= self.threshold
    }

    /// The pieces of `base..base + n` within which the high half of the flat index is fixed:
    /// `(start, len, low half at start, hashed high half)`, `start` relative to `base`.
    fn segments(
        &self,
        base: usize,
        n: usize,
    ) -> impl Iterator<Item = (usize, usize, u32, u32)> + '_ {
        let mut start = 0;
        std::iter::from_fn(move || {
            if start >= n {
                return None;
            }
            let i = base + start;
            let room = (1u64 << 32) - (i as u64 & 0xFFFF_FFFF);
            let len = room.min((n - start) as u64) as usize;
            let piece = (start, len, i as u32, self.hi_term(i));
            start += len;
            Some(piece)
        })
    }

    /// `out[j] = x[j] / (1 - p)` where value `base + j` is kept, else 0.
    pub(crate) fn apply(&self, base: usize, x: &[f32], out: &mut [f32]) {
        for (start, len, lo0, hi) in self.segments(base, x.len()) {
            let (x, out) = (&x[start..start + len], &mut out[start..start + len]);
            // Everything by value (a store through `out` could otherwise alias a field read
            // back every iteration), a plain u32 counter and zipped slices: the loop
            // vectorises eight wide.
            let mask = *self;
            crate::vectorised(move || {
                let mut spread = lo0.wrapping_mul(LO_SPREAD);
                for (o, &v) in out.iter_mut().zip(x) {
                    let keep = mask.hash_spread(spread, hi) >= mask.threshold;
                    *o = if keep { v * mask.scale } else { 0.0 };
                    spread = spread.wrapping_add(LO_SPREAD);
                }
            })
        }
    }

    /// [`Self::apply`] in place.
    pub(crate) fn apply_in_place(&self, base: usize, x: &mut [f32]) {
        for (start, len, lo0, hi) in self.segments(base, x.len()) {
            let x = &mut x[start..start + len];
            let mask = *self;
            crate::vectorised(move || {
                let mut spread = lo0.wrapping_mul(LO_SPREAD);
                for v in x.iter_mut() {
                    let keep = mask.hash_spread(spread, hi) >= mask.threshold;
                    *v = if keep { *v * mask.scale } else { 0.0 };
                    spread = spread.wrapping_add(LO_SPREAD);
                }
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::DropMask;

    #[test]
    fn drop_mask_keeps_about_one_minus_p_and_agrees_with_its_slices() {
        let mask = DropMask::new(7, 0.25);
        let n = 100_000;
        let kept = (0..n).filter(|&i| mask.keep(i)).count();
        // Binomial(1e5, 0.75): standard deviation 137, so 6 sigma is about 820.
        assert!((74_180..75_820).contains(&kept), "kept {kept}");
        // Applying to a slice starting at `base` uses the flat indices base.. (including
        // across the 2^32 boundary, where the index's high half changes).
        for base in [0usize, 12_345, (1usize << 32) - 3] {
            let x = vec![2.0f32; 8];
            let mut out = vec![0.0f32; 8];
            mask.apply(base, &x, &mut out);
            let mut in_place = x.clone();
            mask.apply_in_place(base, &mut in_place);
            assert_eq!(out, in_place);
            for (j, &o) in out.iter().enumerate() {
                let expected = if mask.keep(base + j) { 2.0 / 0.75 } else { 0.0 };
                assert_eq!(o, expected, "base {base} j {j}");
            }
        }
        // Another seed gives another mask.
        let other = DropMask::new(8, 0.25);
        assert!((0..64).any(|i| mask.keep(i) != other.keep(i)));
    }
}
