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
