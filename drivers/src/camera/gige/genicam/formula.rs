//! GenICam formulas (GenICam Standard 2.x, section 2.8.5 "SwissKnife" and the formula grammar): the
//! C-like expressions of SwissKnife, IntSwissKnife and Converter nodes.
//!
//! Evaluated directly while parsing (the formulas are short and evaluated rarely). In integer mode
//! (IntSwissKnife, IntConverter) division truncates; bitwise operators work on the 64-bit integer value
//! in both modes. Nesting is bounded so that a hostile XML cannot overflow the stack.

use super::super::{GigeError, Result};

const MAX_DEPTH: u32 = 64;

/// Evaluates `src` with the variables `vars` (name -> value).
pub fn eval(src: &str, vars: &dyn Fn(&str) -> Option<f64>, int_mode: bool) -> Result<f64> {
    let mut p = Parser {
        s: src.as_bytes(),
        at: 0,
        vars,
        int_mode,
        depth: 0,
    };
    let v = p.ternary()?;
    p.skip_ws();
    if p.at != p.s.len() {
        return Err(p.err("unexpected text"));
    }
    Ok(if int_mode { v.trunc() } else { v })
}

struct Parser<'a> {
    s: &'a [u8],
    at: usize,
    vars: &'a dyn Fn(&str) -> Option<f64>,
    int_mode: bool,
    depth: u32,
}

fn int(v: f64) -> i64 {
    v as i64
}

fn truth(b: bool) -> f64 {
    if b { 1.0 } else { 0.0 }
}

impl Parser<'_> {
    fn err(&self, what: &str) -> GigeError {
        GigeError::GenIcam(format!(
            "formula {:?}: {what} at {}",
            String::from_utf8_lossy(self.s),
            self.at
        ))
    }

    fn skip_ws(&mut self) {
        while self.at < self.s.len() && self.s[self.at].is_ascii_whitespace() {
            self.at += 1;
        }
    }

    fn eat(&mut self, op: &str) -> bool {
        self.skip_ws();
        if self.s[self.at..].starts_with(op.as_bytes()) {
            self.at += op.len();
            true
        } else {
            false
        }
    }

    /// Eats `op` only when it is not the start of a longer operator in `not_followed`.
    fn eat_not(&mut self, op: &str, not_followed: &[u8]) -> bool {
        self.skip_ws();
        let rest = &self.s[self.at..];
        if rest.starts_with(op.as_bytes())
            && !rest.get(op.len()).is_some_and(|c| not_followed.contains(c))
        {
            self.at += op.len();
            true
        } else {
            false
        }
    }

    fn enter(&mut self) -> Result<()> {
        self.depth += 1;
        if self.depth > MAX_DEPTH {
            return Err(self.err("nested too deeply"));
        }
        Ok(())
    }

    fn ternary(&mut self) -> Result<f64> {
        self.enter()?;
        let c = self.binary(0)?;
        let v = if self.eat("?") {
            let a = self.ternary()?;
            if !self.eat(":") {
                return Err(self.err("expected ':'"));
            }
            let b = self.ternary()?;
            if c != 0.0 { a } else { b }
        } else {
            c
        };
        self.depth -= 1;
        Ok(v)
    }

    /// Binary operators by precedence level, lowest first.
    fn binary(&mut self, level: usize) -> Result<f64> {
        if level == 9 {
            return self.product();
        }
        let mut l = self.binary(level + 1)?;
        loop {
            let op = match level {
                0 if self.eat("||") => "||",
                1 if self.eat("&&") => "&&",
                2 if self.eat_not("|", b"|") => "|",
                3 if self.eat("^") => "^",
                4 if self.eat_not("&", b"&") => "&",
                5 if self.eat("<>") => "<>",
                5 if self.eat("=") => "=",
                6 if self.eat("<=") => "<=",
                6 if self.eat(">=") => ">=",
                6 if self.eat_not("<", b"<>") => "<",
                6 if self.eat_not(">", b">") => ">",
                7 if self.eat("<<") => "<<",
                7 if self.eat(">>") => ">>",
                8 if self.eat("+") => "+",
                8 if self.eat("-") => "-",
                9.. => unreachable!("level 9 handled above"),
                _ => return Ok(l),
            };
            let r = self.binary(level + 1)?;
            l = match op {
                "||" => truth(l != 0.0 || r != 0.0),
                "&&" => truth(l != 0.0 && r != 0.0),
                "|" => (int(l) | int(r)) as f64,
                "^" => (int(l) ^ int(r)) as f64,
                "&" => (int(l) & int(r)) as f64,
                "=" => truth(l == r),
                "<>" => truth(l != r),
                "<" => truth(l < r),
                ">" => truth(l > r),
                "<=" => truth(l <= r),
                ">=" => truth(l >= r),
                "<<" => int(l).checked_shl(int(r).clamp(0, 64) as u32).unwrap_or(0) as f64,
                ">>" => int(l).checked_shr(int(r).clamp(0, 64) as u32).unwrap_or(0) as f64,
                "+" => l + r,
                _ => l - r,
            };
        }
    }

    fn product(&mut self) -> Result<f64> {
        let mut l = self.power()?;
        loop {
            if self.eat_not("*", b"*") {
                l *= self.power()?;
            } else if self.eat("/") {
                let r = self.power()?;
                if self.int_mode {
                    if int(r) == 0 {
                        return Err(self.err("integer division by zero"));
                    }
                    l = int(l).wrapping_div(int(r)) as f64;
                } else {
                    l /= r;
                }
            } else if self.eat("%") {
                let r = self.power()?;
                if int(r) == 0 {
                    return Err(self.err("modulo by zero"));
                }
                l = int(l).wrapping_rem(int(r)) as f64;
            } else {
                return Ok(l);
            }
        }
    }

    fn power(&mut self) -> Result<f64> {
        let l = self.unary()?;
        if self.eat("**") {
            self.enter()?;
            let r = self.power()?;
            self.depth -= 1;
            return Ok(l.powf(r));
        }
        Ok(l)
    }

    fn unary(&mut self) -> Result<f64> {
        self.enter()?;
        let v = if self.eat("-") {
            -self.unary()?
        } else if self.eat("+") {
            self.unary()?
        } else if self.eat("~") {
            !int(self.unary()?) as f64
        } else if self.eat("!") {
            truth(self.unary()? == 0.0)
        } else {
            self.atom()?
        };
        self.depth -= 1;
        Ok(v)
    }

    fn atom(&mut self) -> Result<f64> {
        self.skip_ws();
        if self.eat("(") {
            let v = self.ternary()?;
            if !self.eat(")") {
                return Err(self.err("expected ')'"));
            }
            return Ok(v);
        }
        let start = self.at;
        let Some(&c) = self.s.get(self.at) else {
            return Err(self.err("unexpected end"));
        };
        if c.is_ascii_digit() || c == b'.' {
            if self.s[self.at..].starts_with(b"0x") || self.s[self.at..].starts_with(b"0X") {
                self.at += 2;
                while self.s.get(self.at).is_some_and(|c| c.is_ascii_hexdigit()) {
                    self.at += 1;
                }
                let hex = std::str::from_utf8(&self.s[start + 2..self.at]).unwrap_or("");
                return u64::from_str_radix(hex, 16)
                    .map(|v| v as i64 as f64)
                    .map_err(|_| self.err("bad hex"));
            }
            while self
                .s
                .get(self.at)
                .is_some_and(|c| c.is_ascii_digit() || *c == b'.' || *c == b'e' || *c == b'E')
            {
                self.at += 1;
            }
            let num = std::str::from_utf8(&self.s[start..self.at]).unwrap_or("");
            return num.parse::<f64>().map_err(|_| self.err("bad number"));
        }
        if c.is_ascii_alphabetic() || c == b'_' {
            while self
                .s
                .get(self.at)
                .is_some_and(|c| c.is_ascii_alphanumeric() || *c == b'_' || *c == b'.')
            {
                self.at += 1;
            }
            let name = std::str::from_utf8(&self.s[start..self.at])
                .unwrap_or("")
                .to_string();
            if self.eat("(") {
                let a = self.ternary()?;
                if !self.eat(")") {
                    return Err(self.err("expected ')'"));
                }
                return self.function(&name, a);
            }
            return match name.as_str() {
                "PI" => Ok(std::f64::consts::PI),
                "E" => Ok(std::f64::consts::E),
                _ => {
                    (self.vars)(&name).ok_or_else(|| self.err(&format!("unknown variable {name}")))
                }
            };
        }
        Err(self.err("unexpected character"))
    }

    fn function(&self, name: &str, a: f64) -> Result<f64> {
        Ok(match name {
            "SGN" => a.signum(),
            "NEG" => -a,
            "ABS" => a.abs(),
            "SQRT" => a.sqrt(),
            "EXP" => a.exp(),
            "LN" => a.ln(),
            "LG" => a.log10(),
            "SIN" => a.sin(),
            "COS" => a.cos(),
            "TAN" => a.tan(),
            "ASIN" => a.asin(),
            "ACOS" => a.acos(),
            "ATAN" => a.atan(),
            "TRUNC" => a.trunc(),
            "FLOOR" => a.floor(),
            "CEIL" => a.ceil(),
            "ROUND" => a.round(),
            _ => return Err(self.err(&format!("unknown function {name}"))),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::eval;

    fn vars(n: &str) -> Option<f64> {
        match n {
            "WIDTH" => Some(512.0),
            "HEIGHT" => Some(512.0),
            "PIXELFORMAT" => Some(f64::from(0x0108_0001u32)),
            _ => None,
        }
    }

    #[test]
    fn payload_size_formula_of_aravis_fake_camera() {
        let v = eval("WIDTH * HEIGHT * ((PIXELFORMAT>>16)&0xFF) / 8", &vars, true).unwrap();
        assert_eq!(v, 262_144.0);
    }

    #[test]
    fn precedence_ternary_and_errors() {
        assert_eq!(eval("1 + 2 * 3 ** 2", &vars, false).unwrap(), 19.0);
        assert_eq!(eval("(WIDTH = 512) ? 7 : 9", &vars, true).unwrap(), 7.0);
        assert_eq!(eval("1 << 4 | 1", &vars, true).unwrap(), 17.0);
        assert_eq!(eval("7 / 2", &vars, true).unwrap(), 3.0);
        assert!(eval("1 / 0", &vars, true).is_err());
        assert!(eval("NOPE + 1", &vars, true).is_err());
        assert!(eval(&"(".repeat(10_000), &vars, true).is_err());
        assert!(eval("1 +", &vars, true).is_err());
    }
}
