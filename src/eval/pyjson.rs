//! A JSON reader that accepts what Python's `json.load` accepts and yields the same numbers.
//!
//! The reference scorer reads prediction files with Python's `json` module. Two differences
//! from `serde_json`'s defaults would make scores disagree:
//!
//! * Python accepts the literals `NaN`, `Infinity` and `-Infinity` (its `json.dump` writes them);
//! * Python rounds every decimal correctly, while `serde_json` without its `float_roundtrip`
//!   feature may be one unit in the last place off for 17-digit numbers (what `repr` and `ryu`
//!   write). Here numbers go through `str::parse::<f64>`, which rounds correctly.
//!
//! Objects keep their members in file order; a repeated key keeps its first position and its
//! last value, as a Python `dict` built by `json` does. Nesting is limited to
//! [`MAX_DEPTH`] levels so that hostile input cannot overflow the stack.

use crate::dataset::DatasetError;

/// A parsed JSON value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Null,
    Bool(bool),
    /// An integer literal that fits an `i64` (Python's `int`).
    Int(i64),
    /// Any other number: fraction, exponent, a huge integer, `NaN`, `Infinity`.
    Number(f64),
    Str(String),
    Array(Vec<Value>),
    /// Members in file order, keys unique.
    Object(Vec<(String, Value)>),
}

impl Value {
    /// The member `key` of an object (`None` for a missing key or a non-object).
    pub fn get(&self, key: &str) -> Option<&Value> {
        match self {
            Value::Object(m) => m.iter().find(|(k, _)| k == key).map(|(_, v)| v),
            _ => None,
        }
    }

    /// The number, when this is one (Python's `float()` of it: integers rounded to nearest).
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Value::Int(i) => Some(*i as f64),
            Value::Number(x) => Some(*x),
            _ => None,
        }
    }

    /// The same value as a `serde_json::Value`, numbers unchanged, so that serde types can be
    /// read from it. Non-finite numbers, which `serde_json` cannot hold, become `null`.
    pub fn to_serde(&self) -> serde_json::Value {
        use serde_json::Value as J;
        match self {
            Value::Null => J::Null,
            Value::Bool(b) => J::Bool(*b),
            Value::Int(i) => J::from(*i),
            Value::Number(x) => serde_json::Number::from_f64(*x).map_or(J::Null, J::Number),
            Value::Str(s) => J::String(s.clone()),
            Value::Array(a) => J::Array(a.iter().map(Value::to_serde).collect()),
            Value::Object(m) => J::Object(m.iter().map(|(k, v)| (k.clone(), v.to_serde())).collect()),
        }
    }
}

/// Reads a JSON file into a serde type with correctly rounded numbers (`serde_json`'s default
/// float parser can be one ulp off for 17-digit numbers).
pub fn read_exact<T: serde::de::DeserializeOwned>(path: &std::path::Path) -> Result<T, DatasetError> {
    let v = read_value(path)?;
    serde_json::from_value(v.to_serde())
        .map_err(|e| DatasetError::Json { path: path.display().to_string(), source: e })
}

/// Reads and parses a JSON file, with errors that name the file.
pub fn read_value(path: &std::path::Path) -> Result<Value, DatasetError> {
    let json_err = |msg: String| DatasetError::Json {
        path: path.display().to_string(),
        source: <serde_json::Error as serde::de::Error>::custom(msg),
    };
    let bytes =
        std::fs::read(path).map_err(|e| DatasetError::Io { path: path.display().to_string(), source: e })?;
    let text = std::str::from_utf8(&bytes).map_err(|e| json_err(e.to_string()))?;
    parse(text).map_err(|e| json_err(e.to_string()))
}

/// Deepest nesting of arrays and objects accepted.
pub const MAX_DEPTH: usize = 256;

/// Why a text is not JSON; `offset` is a byte offset into the text.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("invalid JSON at byte {offset}: {what}")]
pub struct ParseError {
    pub offset: usize,
    pub what: &'static str,
}

/// Parses a complete JSON text (surrounding whitespace allowed, nothing else).
pub fn parse(text: &str) -> Result<Value, ParseError> {
    let mut p = Parser { s: text.as_bytes(), i: 0 };
    p.ws();
    let v = p.value(0)?;
    p.ws();
    if p.i != p.s.len() {
        return Err(p.err("extra data after the value"));
    }
    Ok(v)
}

struct Parser<'a> {
    s: &'a [u8],
    i: usize,
}

impl Parser<'_> {
    fn err(&self, what: &'static str) -> ParseError {
        ParseError { offset: self.i, what }
    }

    fn ws(&mut self) {
        while let Some(b' ' | b'\t' | b'\n' | b'\r') = self.s.get(self.i) {
            self.i += 1;
        }
    }

    fn eat(&mut self, lit: &str) -> bool {
        if self.s[self.i..].starts_with(lit.as_bytes()) {
            self.i += lit.len();
            true
        } else {
            false
        }
    }

    fn value(&mut self, depth: usize) -> Result<Value, ParseError> {
        match self.s.get(self.i) {
            None => Err(self.err("expected a value")),
            Some(b'{') => self.object(depth + 1),
            Some(b'[') => self.array(depth + 1),
            Some(b'"') => self.string().map(Value::Str),
            Some(b'-' | b'0'..=b'9') => self.number(),
            Some(_) => {
                for (lit, v) in [
                    ("null", Value::Null),
                    ("true", Value::Bool(true)),
                    ("false", Value::Bool(false)),
                    ("NaN", Value::Number(f64::NAN)),
                    ("Infinity", Value::Number(f64::INFINITY)),
                ] {
                    if self.eat(lit) {
                        return Ok(v);
                    }
                }
                Err(self.err("expected a value"))
            }
        }
    }

    fn object(&mut self, depth: usize) -> Result<Value, ParseError> {
        if depth > MAX_DEPTH {
            return Err(self.err("nested too deeply"));
        }
        self.i += 1;
        let mut members: Vec<(String, Value)> = Vec::new();
        self.ws();
        if self.eat("}") {
            return Ok(Value::Object(members));
        }
        loop {
            if self.s.get(self.i) != Some(&b'"') {
                return Err(self.err("expected a member name in double quotes"));
            }
            let key = self.string()?;
            self.ws();
            if !self.eat(":") {
                return Err(self.err("expected ':'"));
            }
            self.ws();
            let v = self.value(depth)?;
            match members.iter_mut().find(|(k, _)| *k == key) {
                Some(slot) => slot.1 = v,
                None => members.push((key, v)),
            }
            self.ws();
            if self.eat("}") {
                return Ok(Value::Object(members));
            }
            if !self.eat(",") {
                return Err(self.err("expected ',' or '}'"));
            }
            self.ws();
        }
    }

    fn array(&mut self, depth: usize) -> Result<Value, ParseError> {
        if depth > MAX_DEPTH {
            return Err(self.err("nested too deeply"));
        }
        self.i += 1;
        let mut items = Vec::new();
        self.ws();
        if self.eat("]") {
            return Ok(Value::Array(items));
        }
        loop {
            items.push(self.value(depth)?);
            self.ws();
            if self.eat("]") {
                return Ok(Value::Array(items));
            }
            if !self.eat(",") {
                return Err(self.err("expected ',' or ']'"));
            }
            self.ws();
        }
    }

    fn digits(&mut self) -> usize {
        let start = self.i;
        while self.s.get(self.i).is_some_and(u8::is_ascii_digit) {
            self.i += 1;
        }
        self.i - start
    }

    /// `-?(0|[1-9][0-9]*)(\.[0-9]+)?([eE][-+]?[0-9]+)?`, or `-Infinity`.
    fn number(&mut self) -> Result<Value, ParseError> {
        let start = self.i;
        if self.eat("-Infinity") {
            return Ok(Value::Number(f64::NEG_INFINITY));
        }
        self.eat("-");
        match self.s.get(self.i) {
            Some(b'0') => self.i += 1,
            Some(b'1'..=b'9') => {
                self.digits();
            }
            _ => return Err(self.err("expected a digit")),
        }
        let mut integer = true;
        if self.s.get(self.i) == Some(&b'.') && self.s.get(self.i + 1).is_some_and(u8::is_ascii_digit) {
            self.i += 1;
            self.digits();
            integer = false;
        }
        if let Some(b'e' | b'E') = self.s.get(self.i) {
            let save = self.i;
            self.i += 1;
            if let Some(b'+' | b'-') = self.s.get(self.i) {
                self.i += 1;
            }
            if self.digits() == 0 {
                // Python's pattern then ends the number before the 'e' (and fails on it next).
                self.i = save;
            } else {
                integer = false;
            }
        }
        let text = std::str::from_utf8(&self.s[start..self.i]).expect("ASCII");
        let x: f64 = text.parse().map_err(|_| self.err("bad number"))?;
        if integer {
            // Python's int; float() of a huge one rounds like parsing its digits (`-0` is 0).
            return Ok(text.parse::<i64>().map_or(Value::Number(x), Value::Int));
        }
        Ok(Value::Number(x))
    }

    fn hex4(&mut self) -> Result<u32, ParseError> {
        let h = self.s.get(self.i..self.i + 4).ok_or_else(|| self.err("truncated \\u escape"))?;
        let h = std::str::from_utf8(h).map_err(|_| self.err("bad \\u escape"))?;
        if !h.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(self.err("bad \\u escape"));
        }
        self.i += 4;
        Ok(u32::from_str_radix(h, 16).expect("hex digits"))
    }

    /// A string; lone surrogates (Python keeps them) become U+FFFD.
    fn string(&mut self) -> Result<String, ParseError> {
        self.i += 1;
        let mut out = String::new();
        loop {
            let start = self.i;
            while let Some(&b) = self.s.get(self.i) {
                if b == b'"' || b == b'\\' || b < 0x20 {
                    break;
                }
                self.i += 1;
            }
            // The input is a &str and we stopped at ASCII bytes, so this is a char boundary.
            out.push_str(std::str::from_utf8(&self.s[start..self.i]).expect("UTF-8"));
            match self.s.get(self.i) {
                None => return Err(self.err("unterminated string")),
                Some(b'"') => {
                    self.i += 1;
                    return Ok(out);
                }
                Some(b'\\') => {
                    self.i += 1;
                    let c = self.s.get(self.i).copied().ok_or_else(|| self.err("unterminated string"))?;
                    self.i += 1;
                    match c {
                        b'"' => out.push('"'),
                        b'\\' => out.push('\\'),
                        b'/' => out.push('/'),
                        b'b' => out.push('\u{8}'),
                        b'f' => out.push('\u{c}'),
                        b'n' => out.push('\n'),
                        b'r' => out.push('\r'),
                        b't' => out.push('\t'),
                        b'u' => {
                            let hi = self.hex4()?;
                            let mut code = hi;
                            if (0xD800..0xDC00).contains(&hi) && self.s[self.i..].starts_with(b"\\u") {
                                let save = self.i;
                                self.i += 2;
                                let lo = self.hex4()?;
                                if (0xDC00..0xE000).contains(&lo) {
                                    code = 0x10000 + ((hi - 0xD800) << 10) + (lo - 0xDC00);
                                } else {
                                    self.i = save;
                                }
                            }
                            out.push(char::from_u32(code).unwrap_or('\u{FFFD}'));
                        }
                        _ => {
                            self.i -= 1;
                            return Err(self.err("invalid escape"));
                        }
                    }
                }
                Some(_) => return Err(self.err("control character in string")),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_python_literals_and_structure() {
        let v = parse(
            " {\"a\": [1, -0, -0.0, 2.5e-3, NaN, Infinity, -Infinity, true, null, \"x\\u00e9\\n\"]} \n",
        )
        .unwrap();
        let a = match v.get("a") {
            Some(Value::Array(a)) => a,
            other => panic!("{other:?}"),
        };
        assert_eq!(a[0], Value::Int(1));
        assert_eq!(a[1], Value::Int(0));
        assert!(a[1].as_f64().unwrap().is_sign_positive(), "-0 is the int 0");
        assert!(a[2].as_f64().unwrap().is_sign_negative());
        assert_eq!(a[3], Value::Number(0.0025));
        assert!(a[4].as_f64().unwrap().is_nan());
        assert_eq!(a[5], Value::Number(f64::INFINITY));
        assert_eq!(a[6], Value::Number(f64::NEG_INFINITY));
        assert_eq!(a[7], Value::Bool(true));
        assert_eq!(a[8], Value::Null);
        assert_eq!(a[9], Value::Str("x\u{e9}\n".into()));
    }

    #[test]
    fn duplicate_keys_keep_first_position_and_last_value() {
        let v = parse(r#"{"a": 1, "b": 2, "a": 3}"#).unwrap();
        assert_eq!(v, Value::Object(vec![("a".into(), Value::Int(3)), ("b".into(), Value::Int(2))]));
    }

    #[test]
    fn numbers_round_correctly() {
        // 17 significant digits: a single correctly rounded conversion is needed.
        for s in ["0.30000000000000004", "0.12345678901234568", "-0.8660254037844386", "1e400"] {
            assert_eq!(parse(s).unwrap(), Value::Number(s.parse().unwrap()), "{s}");
        }
        assert_eq!(parse("1e400").unwrap(), Value::Number(f64::INFINITY));
        // Integers: exact in an i64, beyond it rounded once like Python's float(int).
        assert_eq!(parse("9007199254740993").unwrap().as_f64(), Some(9007199254740992.0));
        let big = "123456789012345678901234567890";
        assert_eq!(parse(big).unwrap(), Value::Number(big.parse().unwrap()));
    }

    #[test]
    fn serde_conversion_keeps_exact_numbers() {
        // The 17-digit value below is one that serde_json's default parser misreads.
        let mut found = None;
        for k in 0..2000u32 {
            let x = 0.1 + f64::from(k) * 1.2345678901234567e-4;
            let text = format!("{x:?}");
            if serde_json::from_str::<f64>(&text).unwrap() != x {
                found = Some((x, text));
                break;
            }
        }
        let (x, text) = found.expect("some 17-digit number that serde_json rounds differently");
        let v = parse(&format!("{{\"p\": [{text}, 2, NaN]}}")).unwrap().to_serde();
        assert_eq!(v["p"][0].as_f64(), Some(x));
        assert_eq!(v["p"][1].as_i64(), Some(2));
        assert!(v["p"][2].is_null());
    }

    #[test]
    fn surrogates() {
        assert_eq!(parse(r#""\ud83d\ude00""#).unwrap(), Value::Str("\u{1F600}".into()));
        assert_eq!(parse(r#""\ud800x""#).unwrap(), Value::Str("\u{FFFD}x".into()));
    }

    #[test]
    fn rejects_what_python_rejects() {
        for bad in [
            "",
            "[1,]",
            "{\"a\" 1}",
            "[01]",
            "[1.]",
            "[.5]",
            "-",
            "-NaN",
            "nan",
            "[1] x",
            "{'a': 1}",
            "\"a\tb\"",
            "\"\\x\"",
            "[1e]",
            "{\"a\": 1,}",
            "\u{feff}[]",
        ] {
            assert!(parse(bad).is_err(), "{bad:?} should fail");
        }
    }

    #[test]
    fn deep_nesting_is_an_error_not_a_crash() {
        let deep = "[".repeat(100_000) + &"]".repeat(100_000);
        assert_eq!(parse(&deep).unwrap_err().what, "nested too deeply");
        let ok = "[".repeat(MAX_DEPTH) + &"]".repeat(MAX_DEPTH);
        assert!(parse(&ok).is_ok());
    }
}
