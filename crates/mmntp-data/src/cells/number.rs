//! Number parsing and printing for the CSV hot loops.
//!
//! highD cells are short plain decimals (`362.26`, `-0.13`, `1047`). Going through `str` and
//! `f64::from_str` for each of the ~20 cells of a row dominates reading time, so the common
//! shape is parsed straight from bytes; anything else (exponents, `NaN`, `inf`, long
//! mantissas) falls back to the standard library, which is correct for every input.

/// `10^k` for the exactly representable powers (`k <= 22`).
const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

fn trim(bytes: &[u8]) -> &[u8] {
    // Cells almost never carry spaces: check the two ends before searching.
    match (bytes.first(), bytes.last()) {
        (Some(a), Some(b)) if !a.is_ascii_whitespace() && !b.is_ascii_whitespace() => {
            return bytes;
        }
        _ => {}
    }
    let start = bytes
        .iter()
        .position(|b| !b.is_ascii_whitespace())
        .unwrap_or(bytes.len());
    let end = bytes
        .iter()
        .rposition(|b| !b.is_ascii_whitespace())
        .map_or(start, |e| e + 1);
    &bytes[start..end]
}

/// Parses a real number. `None` when the cell is not a number at all; NaN and infinities
/// are returned as such so the caller can report them as non-finite rather than malformed.
pub(crate) fn parse_f64(cell: &[u8]) -> Option<f64> {
    let bytes = trim(cell);
    if let Some(v) = parse_plain_decimal(bytes) {
        return Some(v);
    }
    std::str::from_utf8(bytes).ok()?.parse::<f64>().ok()
}

/// `[-+]digits[.digits]` with at most 19 significant digits. Clinger's fast path: when the
/// mantissa is below 2^53 and the power of ten is exact, one division is correctly rounded,
/// so the result is bit-identical to `f64::from_str`.
fn parse_plain_decimal(bytes: &[u8]) -> Option<f64> {
    let (negative, digits) = match bytes.first()? {
        b'-' => (true, &bytes[1..]),
        b'+' => (false, &bytes[1..]),
        _ => (false, bytes),
    };
    let mut mantissa: u64 = 0;
    let mut n_digits = 0usize;
    let mut frac_digits = 0usize;
    let mut seen_point = false;
    for &b in digits {
        match b {
            b'0'..=b'9' => {
                if n_digits >= 19 {
                    return None;
                }
                mantissa = mantissa * 10 + u64::from(b - b'0');
                n_digits += 1;
                if seen_point {
                    frac_digits += 1;
                }
            }
            b'.' if !seen_point => seen_point = true,
            _ => return None,
        }
    }
    if n_digits == 0 || mantissa >= (1u64 << 53) || frac_digits >= POW10.len() {
        return None;
    }
    let magnitude = mantissa as f64 / POW10[frac_digits];
    Some(if negative { -magnitude } else { magnitude })
}

/// Parses an integer; an integral real such as `3.0` or `3.00e0` is accepted too, because
/// some exporters write every column as a float.
pub(crate) fn parse_i64(cell: &[u8]) -> Option<i64> {
    let bytes = trim(cell);
    let (negative, digits) = match bytes.first()? {
        b'-' => (true, &bytes[1..]),
        b'+' => (false, &bytes[1..]),
        _ => (false, bytes),
    };
    if !digits.is_empty() && digits.len() <= 18 && digits.iter().all(u8::is_ascii_digit) {
        let magnitude = digits
            .iter()
            .fold(0i64, |acc, &b| acc * 10 + i64::from(b - b'0'));
        return Some(if negative { -magnitude } else { magnitude });
    }
    let real = parse_f64(bytes)?;
    (real.is_finite() && real.fract() == 0.0 && real.abs() < 9.0e15).then_some(real as i64)
}

/// Appends `value` with exactly `decimals` digits after the point (no exponent), the way
/// highD prints its columns. Integer arithmetic keeps this several times faster than
/// `format!("{:.2}")`; values too large for it go through `format!`.
pub(crate) fn push_fixed(out: &mut Vec<u8>, value: f64, decimals: u32) {
    let decimals = decimals.min(9);
    let scale = 10u64.pow(decimals);
    let scaled = (value * scale as f64).round();
    if scaled.is_nan() || scaled.abs() >= 9.0e15 {
        out.extend_from_slice(format!("{value:.prec$}", prec = decimals as usize).as_bytes());
        return;
    }
    let scaled = scaled as i64;
    // A value that rounds to zero prints as `0.00`, never `-0.00`.
    if scaled < 0 {
        out.push(b'-');
    }
    let magnitude = scaled.unsigned_abs();
    push_u64(out, magnitude / scale);
    if decimals > 0 {
        out.push(b'.');
        let frac = magnitude % scale;
        let mut digits = [b'0'; 9];
        let mut rest = frac;
        for slot in digits[..decimals as usize].iter_mut().rev() {
            *slot = b'0' + (rest % 10) as u8;
            rest /= 10;
        }
        out.extend_from_slice(&digits[..decimals as usize]);
    }
}

pub(crate) fn push_u64(out: &mut Vec<u8>, mut value: u64) {
    let mut digits = [0u8; 20];
    let mut start = digits.len();
    loop {
        start -= 1;
        digits[start] = b'0' + (value % 10) as u8;
        value /= 10;
        if value == 0 {
            break;
        }
    }
    out.extend_from_slice(&digits[start..]);
}

pub(crate) fn push_i64(out: &mut Vec<u8>, value: i64) {
    if value < 0 {
        out.push(b'-');
    }
    push_u64(out, value.unsigned_abs());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_decimals_match_the_standard_library_bit_for_bit() {
        for s in [
            "362.26",
            "-0.13",
            "0",
            "-0.00",
            "21.68",
            "40.85",
            "0.30",
            "1e-3",
            "12345.6789",
            "+7.5",
            ".5",
            "5.",
            "0.1",
            "123456789012345678",
        ] {
            let ours = parse_f64(s.as_bytes()).unwrap();
            let std: f64 = s.parse().unwrap();
            assert_eq!(ours.to_bits(), std.to_bits(), "{s}");
        }
    }

    #[test]
    fn rejects_what_is_not_a_number_and_passes_non_finite_through() {
        for s in ["", "-", ".", "abc", "1.2.3", "1,5", "--1"] {
            assert_eq!(parse_f64(s.as_bytes()), None, "{s:?}");
        }
        assert!(parse_f64(b"NaN").unwrap().is_nan());
        assert_eq!(parse_f64(b"-inf"), Some(f64::NEG_INFINITY));
    }

    #[test]
    fn integers_accept_integral_reals_only() {
        assert_eq!(parse_i64(b" 1047 "), Some(1047));
        assert_eq!(parse_i64(b"-3"), Some(-3));
        assert_eq!(parse_i64(b"3.0"), Some(3));
        assert_eq!(parse_i64(b"3.5"), None);
        assert_eq!(parse_i64(b"x"), None);
        assert_eq!(parse_i64(b"NaN"), None);
    }

    #[test]
    fn fixed_printing_rounds_like_highd() {
        let cases = [
            (362.264, 2, "362.26"),
            (-0.004, 2, "0.00"),
            (-0.006, 2, "-0.01"),
            (40.85, 2, "40.85"),
            (7.0, 0, "7"),
            (-12.5, 3, "-12.500"),
            (1.0e20, 2, "100000000000000000000.00"),
        ];
        for (value, decimals, expected) in cases {
            let mut out = Vec::new();
            push_fixed(&mut out, value, decimals);
            assert_eq!(String::from_utf8(out).unwrap(), expected, "{value}");
        }
        let mut out = Vec::new();
        push_i64(&mut out, -905);
        push_u64(&mut out, 0);
        assert_eq!(out, b"-9050");
    }
}
