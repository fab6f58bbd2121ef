//! Numbers into NXC source without silent rounding.
//!
//! Two facts about the target shape this module:
//!
//! - The brick's `float` is IEEE 754 single precision, so a gain reaches the program as the
//!   nearest 32-bit float. [`BrickFloat`] computes that value and says so in the program.
//! - `nbc` 1.2 has no exponent notation (`1e20` is a syntax error), writes decimals into its
//!   intermediate code with at most about 10 decimal places and 15 significant digits
//!   (`0.00000001234` becomes `0.0000000123`, `1e-20` becomes `0`) and fails on integral values
//!   above 2^63. So a constant is written as a plain decimal only when that decimal *is* the 32-bit
//!   value and is short enough for nbc; otherwise as `nxtbal_pow2(m, e)` = m · 2^e with an integer
//!   mantissa `m` below 2^24, which the program computes exactly by doubling or halving.
//!
//! [`float_literal`] writes the shortest decimal that reads back as the same `f64` (no exponent,
//! always a decimal point), for comments and provenance.

/// Why a number cannot go into an NXC program.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LiteralError {
    /// NaN or infinite.
    #[error("{what} = {value} is not a finite number")]
    NotFinite {
        /// Which constant.
        what: String,
        /// Its value.
        value: f64,
    },
    /// Beyond the 32-bit float range (about ±3.4e38).
    #[error("{what} = {value} is too large for the brick's 32-bit floats (at most about 3.4e38)")]
    Overflow {
        /// Which constant.
        what: String,
        /// Its value.
        value: f64,
    },
    /// Non-zero but below the smallest 32-bit float (about 1.4e-45): it would become 0.
    #[error("{what} = {value} is too small for the brick's 32-bit floats: it would become 0")]
    Underflow {
        /// Which constant.
        what: String,
        /// Its value.
        value: f64,
    },
}

/// The shortest decimal that parses back to exactly `value`, written without an exponent and
/// always with a decimal point (`19800.0`, `-0.07`, `100000000000000000000.0`); `None` for NaN and
/// infinities.
pub fn float_literal(value: f64) -> Option<String> {
    if !value.is_finite() {
        return None;
    }
    let sign = if value.is_sign_negative() { "-" } else { "" };
    // `{:e}` gives the shortest round-trip digits: d[.ddd]e[-]N.
    let sci = format!("{:e}", value.abs());
    let (mantissa, exp) = sci.split_once('e')?;
    let exp: i32 = exp.parse().ok()?;
    let digits: String = mantissa.chars().filter(char::is_ascii_digit).collect();
    // value = 0.digits * 10^(exp + 1)
    let point = exp + 1;
    let body = if point <= 0 {
        format!("0.{}{}", "0".repeat((-point) as usize), digits)
    } else if point as usize >= digits.len() {
        format!("{}{}.0", digits, "0".repeat(point as usize - digits.len()))
    } else {
        let (int, frac) = digits.split_at(point as usize);
        format!("{int}.{frac}")
    };
    Some(format!("{sign}{body}"))
}

/// A constant as the brick will hold it: the nearest 32-bit float and how to write it in NXC.
#[derive(Debug, Clone, PartialEq)]
pub struct BrickFloat {
    /// The value asked for.
    pub given: f64,
    /// The nearest 32-bit float: what the program computes with.
    pub on_brick: f32,
    /// An NXC expression whose value is exactly `on_brick`.
    pub expression: String,
}

impl BrickFloat {
    /// Whether the brick holds exactly the value asked for.
    pub fn is_exact(&self) -> bool {
        f64::from(self.on_brick) == self.given
    }
}

/// The most decimal places nbc keeps in a plain literal.
const MAX_PLAIN_DECIMALS: i32 = 10;

/// The 32-bit float nearest `value` and an exact NXC expression for it. `what` names the
/// constant in errors.
pub fn brick_float(what: &str, value: f64) -> Result<BrickFloat, LiteralError> {
    let err_what = || what.to_string();
    if !value.is_finite() {
        return Err(LiteralError::NotFinite {
            what: err_what(),
            value,
        });
    }
    let single = value as f32;
    if single.is_infinite() {
        return Err(LiteralError::Overflow {
            what: err_what(),
            value,
        });
    }
    if single == 0.0 && value != 0.0 {
        return Err(LiteralError::Underflow {
            what: err_what(),
            value,
        });
    }
    let expression = single_expression(single);
    Ok(BrickFloat {
        given: value,
        on_brick: single,
        expression,
    })
}

/// `m · 2^e` with `m` odd (or zero) and |m| < 2^24, exactly `x`.
fn decompose(x: f32) -> (i64, i32) {
    if x == 0.0 {
        return (0, 0);
    }
    let bits = x.to_bits();
    let negative = bits >> 31 == 1;
    let biased = ((bits >> 23) & 0xff) as i32;
    let fraction = i64::from(bits & 0x7f_ffff);
    let (mut m, mut e) = if biased == 0 {
        (fraction, -149)
    } else {
        (fraction | 0x80_0000, biased - 150)
    };
    while m % 2 == 0 {
        m /= 2;
        e += 1;
    }
    (if negative { -m } else { m }, e)
}

fn single_expression(x: f32) -> String {
    if x == 0.0 {
        return "0.0".into();
    }
    let (m, e) = decompose(x);
    if (0..24).contains(&e) && (m.unsigned_abs() << e) < (1 << 24) {
        // A whole number below 2^24: exact as a literal.
        return format!("{}.0", m << e);
    }
    if (-MAX_PLAIN_DECIMALS..0).contains(&e) {
        // m / 2^k has exactly k decimal places; with k <= 10 nbc keeps every digit.
        if let Some(text) = float_literal(f64::from(x)) {
            let significant = text.chars().filter(char::is_ascii_digit).count();
            if significant <= 15 {
                return text;
            }
        }
    }
    format!("nxtbal_pow2({m}.0, {e})")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn literals_read_back_bit_for_bit() {
        let values = [
            19800.0,
            630.0,
            -630.25,
            0.1,
            -0.07,
            1.0 / 9.0,
            1e20,
            -1e20,
            1.5e300,
            1e-7,
            1.2345678901234567e-5,
            5e-324,
            -2.2250738585072014e-308,
            123456789.123,
            0.0,
            -0.0,
            f64::MAX,
            f64::MIN_POSITIVE,
        ];
        for v in values {
            let text = float_literal(v).unwrap();
            assert!(text.contains('.'), "{text}");
            assert!(!text.contains('e'), "{text}");
            let back: f64 = text.parse().unwrap();
            assert_eq!(back.to_bits(), v.to_bits(), "{v:?} -> {text}");
        }
        assert_eq!(float_literal(19800.0).unwrap(), "19800.0");
        assert_eq!(float_literal(1e20).unwrap(), "100000000000000000000.0");
        assert_eq!(float_literal(-0.07).unwrap(), "-0.07");
        assert_eq!(float_literal(1.5e-7).unwrap(), "0.00000015");
        assert_eq!(float_literal(f64::NAN), None);
    }

    /// Evaluates the expressions this module writes, as the brick would in 32-bit floats.
    fn eval(expr: &str) -> f32 {
        if let Some(args) = expr.strip_prefix("nxtbal_pow2(") {
            let args = args.trim_end_matches(')');
            let (m, e) = args.split_once(", ").unwrap();
            let mut x: f32 = m.parse().unwrap();
            let mut e: i32 = e.parse().unwrap();
            while e > 0 {
                x *= 2.0;
                e -= 1;
            }
            while e < 0 {
                x *= 0.5;
                e += 1;
            }
            x
        } else {
            expr.parse().unwrap()
        }
    }

    #[test]
    fn brick_floats_are_exact_32_bit_values() {
        for v in [
            19800.0,
            630.0,
            7.5,
            1.15,
            0.07,
            0.1,
            -0.02,
            1.0 / 9.0,
            1e20,
            -1e20,
            1e-20,
            1e-40,
            3.0e38,
            0.0005,
            16777215.0,
            16777217.0,
            -123.456,
        ] {
            let b = brick_float("K", v).unwrap();
            assert_eq!(b.on_brick, v as f32);
            assert_eq!(
                eval(&b.expression).to_bits(),
                b.on_brick.to_bits(),
                "{v} {b:?}"
            );
            assert!(!b.expression.contains('e') || b.expression.starts_with("nxtbal_pow2"));
        }
        assert_eq!(brick_float("K", 19800.0).unwrap().expression, "19800.0");
        assert_eq!(brick_float("K", 7.5).unwrap().expression, "7.5");
        assert!(brick_float("K", 19800.0).unwrap().is_exact());
        assert!(!brick_float("K", 0.1).unwrap().is_exact());
        assert!(matches!(
            brick_float("K1", 1e39),
            Err(LiteralError::Overflow { .. })
        ));
        assert!(matches!(
            brick_float("K1", 1e-50),
            Err(LiteralError::Underflow { .. })
        ));
        let e = brick_float("K2", f64::NAN).unwrap_err();
        assert!(e.to_string().contains("K2"));
    }
}
