//! The RON metadata of our files as JSON, for readers without a RON parser
//! (Python's standard library, `jq`).
//!
//! The translation is of the text, not of the Rust values: it covers exactly
//! the subset `ron::to_string` writes for our types and maps it value for
//! value as `python/agmr/ron.py` reads it:
//!
//! | RON                         | JSON                            |
//! |-----------------------------|---------------------------------|
//! | struct `(a: 1, b: 2)`       | object `{"a":1,"b":2}`          |
//! | tuple `(1, 2)`, list, `()`  | array                           |
//! | `None` / `Some(x)`          | `null` / `x`                    |
//! | unit variant `Mean`         | string `"Mean"`                 |
//! | variant with data `V(..)`   | `{"V": ..}` (object or array)   |
//! | `inf`, `-inf`, `NaN`        | strings `"inf"`, `"-inf"`, `"NaN"` |
//!
//! Integers keep their digits (a u64 seed stays exact, which a JSON reader
//! that maps numbers to f64 would not give back: read with an exact-integer
//! parser such as Python's `json`). Floats keep their shortest text, so an
//! f32 field reads back as the f64 nearest that text: narrow it to f32 to
//! get the field's bits. JSON has no non-finite numbers, hence the strings
//! (`agmr_p` may be `inf`).

use std::fmt::Write;

/// Why a RON text could not be translated: where, and what was expected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("RON metadata, at byte {offset}: {what}")]
pub struct JsonError {
    /// Byte offset into the RON text.
    pub offset: usize,
    /// What was found or expected there.
    pub what: String,
}

/// The JSON text (compact, fields in their RON order) of the RON text `ron`.
pub fn from_ron(ron: &str) -> Result<String, JsonError> {
    let mut p = Parser { s: ron.as_bytes(), i: 0, out: String::with_capacity(ron.len() + ron.len() / 4) };
    p.value()?;
    p.ws();
    if p.i != p.s.len() {
        return Err(p.fail("trailing text"));
    }
    Ok(p.out)
}

struct Parser<'a> {
    s: &'a [u8],
    i: usize,
    out: String,
}

impl Parser<'_> {
    fn fail(&self, what: &str) -> JsonError {
        JsonError { offset: self.i, what: what.to_string() }
    }

    /// Skips white space and `//` comments (pretty RON may have both).
    fn ws(&mut self) {
        while self.i < self.s.len() {
            if self.s[self.i].is_ascii_whitespace() {
                self.i += 1;
            } else if self.s[self.i..].starts_with(b"//") {
                while self.i < self.s.len() && self.s[self.i] != b'\n' {
                    self.i += 1;
                }
            } else {
                break;
            }
        }
    }

    fn peek(&mut self) -> Option<u8> {
        self.ws();
        self.s.get(self.i).copied()
    }

    fn expect(&mut self, c: u8) -> Result<(), JsonError> {
        if self.peek() != Some(c) {
            return Err(self.fail(&format!("expected '{}'", c as char)));
        }
        self.i += 1;
        Ok(())
    }

    fn ident(&mut self) -> Option<String> {
        let start = self.i;
        let s = self.s;
        if !matches!(s.get(start), Some(c) if c.is_ascii_alphabetic() || *c == b'_') {
            return None;
        }
        let mut end = start + 1;
        while matches!(s.get(end), Some(c) if c.is_ascii_alphanumeric() || *c == b'_') {
            end += 1;
        }
        self.i = end;
        // ASCII by construction.
        Some(String::from_utf8_lossy(&s[start..end]).into_owned())
    }

    fn value(&mut self) -> Result<(), JsonError> {
        match self.peek() {
            Some(b'(') => self.paren(),
            Some(b'[') => self.items(b'[', b']'),
            Some(b'"') => self.string(),
            Some(c) if c.is_ascii_alphabetic() || c == b'_' => {
                let start = self.i;
                let name = self.ident().unwrap_or_default();
                match name.as_str() {
                    "inf" | "NaN" => {
                        self.i = start;
                        self.number()
                    }
                    "true" | "false" => {
                        self.out.push_str(&name);
                        Ok(())
                    }
                    "None" => {
                        self.out.push_str("null");
                        Ok(())
                    }
                    "Some" if self.peek() == Some(b'(') => {
                        self.i += 1;
                        self.value()?;
                        self.expect(b')')
                    }
                    _ if self.peek() == Some(b'(') => {
                        let _ = write!(self.out, "{{\"{name}\":");
                        self.paren()?;
                        self.out.push('}');
                        Ok(())
                    }
                    _ => {
                        let _ = write!(self.out, "\"{name}\"");
                        Ok(())
                    }
                }
            }
            Some(_) => self.number(),
            None => Err(self.fail("expected a value, found the end")),
        }
    }

    /// A number: integers as their digits, floats in JSON's form, the
    /// non-finite ones as strings.
    fn number(&mut self) -> Result<(), JsonError> {
        let start = self.i;
        let s = self.s;
        let mut end = start;
        while matches!(s.get(end), Some(c) if c.is_ascii_alphanumeric() || matches!(c, b'+' | b'-' | b'.' | b'_')) {
            end += 1;
        }
        let text: String = String::from_utf8_lossy(&s[start..end]).replace('_', "");
        let body = text.strip_prefix('+').unwrap_or(&text);
        let (sign, digits) = match body.strip_prefix('-') {
            Some(d) => ("-", d),
            None => ("", body),
        };
        let bad = || JsonError { offset: start, what: format!("expected a value, found {:?}", text) };
        match digits {
            "inf" => {
                let _ = write!(self.out, "\"{sign}inf\"");
            }
            "NaN" => self.out.push_str("\"NaN\""),
            _ => {
                let valid = !digits.is_empty()
                    && digits.parse::<f64>().is_ok()
                    && digits.bytes().all(|c| c.is_ascii_digit() || b".eE+-".contains(&c));
                if !valid {
                    return Err(bad());
                }
                // JSON wants a digit on both sides of the point: `.5` and `5.` are RON only.
                let (mantissa, exp) = match digits.find(['e', 'E']) {
                    Some(k) => digits.split_at(k),
                    None => (digits, ""),
                };
                let mut m = mantissa.to_string();
                if m.starts_with('.') {
                    m.insert(0, '0');
                }
                if m.ends_with('.') {
                    m.push('0');
                }
                if m.is_empty() || !m.starts_with(|c: char| c.is_ascii_digit()) {
                    return Err(bad());
                }
                let _ = write!(self.out, "{sign}{m}{exp}");
            }
        }
        self.i = end;
        Ok(())
    }

    /// A string, unescaped from RON and escaped again as JSON.
    fn string(&mut self) -> Result<(), JsonError> {
        self.i += 1;
        let mut v: Vec<u8> = Vec::new();
        loop {
            let Some(&c) = self.s.get(self.i) else { return Err(self.fail("unterminated string")) };
            match c {
                b'"' => {
                    self.i += 1;
                    break;
                }
                b'\\' => {
                    let e = self.s.get(self.i + 1).copied();
                    let plain = match e {
                        Some(b'"') => Some(b'"'),
                        Some(b'\'') => Some(b'\''),
                        Some(b'\\') => Some(b'\\'),
                        Some(b'n') => Some(b'\n'),
                        Some(b't') => Some(b'\t'),
                        Some(b'r') => Some(b'\r'),
                        Some(b'0') => Some(0),
                        _ => None,
                    };
                    if let Some(p) = plain {
                        v.push(p);
                        self.i += 2;
                        continue;
                    }
                    if e != Some(b'u') || self.s.get(self.i + 2) != Some(&b'{') {
                        return Err(self.fail("unknown escape"));
                    }
                    let close = self.s[self.i..].iter().position(|&b| b == b'}').map(|k| self.i + k);
                    let ch = close
                        .and_then(|end| std::str::from_utf8(&self.s[self.i + 3..end]).ok().map(|h| (end, h)))
                        .and_then(|(end, h)| u32::from_str_radix(h, 16).ok().and_then(char::from_u32).map(|c| (end, c)));
                    let Some((end, ch)) = ch else { return Err(self.fail("bad \\u{..} escape")) };
                    let mut buf = [0u8; 4];
                    v.extend_from_slice(ch.encode_utf8(&mut buf).as_bytes());
                    self.i = end + 1;
                }
                _ => {
                    v.push(c);
                    self.i += 1;
                }
            }
        }
        let text = String::from_utf8(v).map_err(|_| self.fail("a string that is not UTF-8"))?;
        self.out.push_str(&serde_json::Value::String(text).to_string());
        Ok(())
    }

    /// Comma-separated `item`s up to `close` (a trailing comma allowed).
    fn entries(&mut self, close: u8, mut item: impl FnMut(&mut Self) -> Result<(), JsonError>) -> Result<(), JsonError> {
        let mut first = true;
        while self.peek() != Some(close) {
            if self.peek().is_none() {
                return Err(self.fail(&format!("expected '{}', found the end", close as char)));
            }
            if !first {
                self.out.push(',');
            }
            first = false;
            item(self)?;
            match self.peek() {
                Some(b',') => self.i += 1,
                Some(c) if c == close => {}
                _ => return Err(self.fail(&format!("expected ',' or '{}'", close as char))),
            }
        }
        self.i += 1;
        Ok(())
    }

    /// A list or tuple as an array.
    fn items(&mut self, open: u8, close: u8) -> Result<(), JsonError> {
        self.expect(open)?;
        self.out.push('[');
        self.entries(close, Self::value)?;
        self.out.push(']');
        Ok(())
    }

    /// `(k: v, ..)` as an object, or a tuple `(v, ..)` as an array.
    fn paren(&mut self) -> Result<(), JsonError> {
        let start = self.i;
        self.expect(b'(')?;
        self.ws();
        let is_struct = self.ident().is_some() && self.peek() == Some(b':');
        self.i = start;
        if !is_struct {
            return self.items(b'(', b')');
        }
        self.expect(b'(')?;
        self.out.push('{');
        self.entries(b')', |p| {
            p.ws();
            let Some(name) = p.ident() else { return Err(p.fail("expected a field name")) };
            p.expect(b':')?;
            let _ = write!(p.out, "\"{name}\":");
            p.value()
        })?;
        self.out.push('}');
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn json(ron: &str) -> serde_json::Value {
        let text = from_ron(ron).unwrap_or_else(|e| panic!("{ron}: {e}"));
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("{ron} gave {text}, not JSON: {e}"))
    }

    #[test]
    fn every_form_our_types_write() {
        let v =
            json(r#"(a:Some(1.5e-3),b:None,c:[1,2,],d:Centered(gain:10.0),e:(1,"x\"y"),f:Mean,g:-inf,h:true,i:(),j:V(3,4),k:NaN,l:inf)"#);
        let want = serde_json::json!({
            "a": 1.5e-3, "b": null, "c": [1, 2], "d": {"Centered": {"gain": 10.0}}, "e": [1, "x\"y"],
            "f": "Mean", "g": "-inf", "h": true, "i": [], "j": {"V": [3, 4]}, "k": "NaN", "l": "inf",
        });
        assert_eq!(v, want);
    }

    #[test]
    fn fields_keep_their_order_and_integers_their_digits() {
        assert_eq!(
            from_ron("(z:18446744073709551615,a:-9223372036854775808,m:0)").unwrap(),
            r#"{"z":18446744073709551615,"a":-9223372036854775808,"m":0}"#
        );
        let v = json(&format!("(seed:{})", u64::MAX));
        assert_eq!(v["seed"].as_u64(), Some(u64::MAX));
    }

    #[test]
    fn a_float_reads_back_to_its_bits() {
        #[derive(serde::Serialize)]
        struct S {
            x: f32,
            y: f64,
            z: f32,
        }
        let s = S { x: 0.1, y: 1e-8, z: f32::MIN_POSITIVE };
        let v = json(&ron::to_string(&s).unwrap());
        assert_eq!((v["x"].as_f64().unwrap() as f32).to_bits(), s.x.to_bits());
        assert_eq!(v["y"].as_f64().unwrap().to_bits(), s.y.to_bits());
        assert_eq!((v["z"].as_f64().unwrap() as f32).to_bits(), s.z.to_bits());
        assert_eq!(from_ron("(a:.5,b:5.,c:+2,d:1_000)").unwrap(), r#"{"a":0.5,"b":5.0,"c":2,"d":1000}"#);
    }

    #[test]
    fn pretty_text_with_comments_and_escapes() {
        let v = json("(\n    // a comment\n    name: \"tab\\there \\u{e9}\",\n    list: [\n        1,\n    ],\n)");
        assert_eq!(v, serde_json::json!({"name": "tab\there \u{e9}", "list": [1]}));
    }

    #[test]
    fn errors_name_their_offset() {
        assert_eq!(from_ron("(a:1").unwrap_err().offset, 4);
        assert_eq!(from_ron("(a:1) x").unwrap_err(), JsonError { offset: 6, what: "trailing text".into() });
        assert_eq!(from_ron("(a:1.2.3)").unwrap_err().offset, 3);
        assert!(from_ron("\"open").unwrap_err().what.contains("unterminated"));
        assert!(from_ron(r#""\q""#).unwrap_err().what.contains("escape"));
        assert!(from_ron("(a:-)").is_err());
    }

    #[test]
    fn a_nested_config_translates() {
        // The shape of our largest metadata (a training config): nested
        // structs, options, enums with and without data, lists of tuples.
        #[derive(serde::Serialize)]
        enum Kind {
            Plain,
            Sized { n: u32 },
        }
        #[derive(serde::Serialize)]
        struct Inner {
            lr: f32,
            kind: Kind,
        }
        #[derive(serde::Serialize)]
        struct Config {
            hidden: Vec<usize>,
            inner: Inner,
            clip: Option<f64>,
            pairs: Vec<(String, i64)>,
            kinds: Vec<Kind>,
        }
        let cfg = Config {
            hidden: vec![256, 128],
            inner: Inner { lr: 0.25, kind: Kind::Plain },
            clip: None,
            pairs: vec![("a".into(), -3)],
            kinds: vec![Kind::Sized { n: 7 }],
        };
        let v = json(&ron::to_string(&cfg).unwrap());
        assert_eq!(
            v,
            serde_json::json!({
                "hidden": [256, 128],
                "inner": { "lr": 0.25, "kind": "Plain" },
                "clip": null,
                "pairs": [["a", -3]],
                "kinds": [{ "Sized": { "n": 7 } }],
            })
        );
    }
}
