//! The physics' JSON reply, decoded without allocating: a strict JSON scanner over the
//! datagram's bytes that keeps only the fields the bridge reads, into fixed arrays.
//!
//! The scanner accepts exactly what a JSON parser accepts (RFC 8259: the number grammar,
//! string escapes with paired surrogates, no control characters in strings, no trailing
//! commas, nesting at most 127 deep as serde_json's, only ASCII whitespace between
//! tokens) and skips every field it does not read. Duplicate keys: the last one counts.
//! Numbers are read with the standard library's correctly rounded parser, so every value
//! is the one a JSON parser with exact float parsing gives.

/// How the physics reports the attitude.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Attitude {
    /// `attitude`: roll, pitch, yaw (aerospace ZYX Euler, FRD in NED), rad.
    Euler([f64; 3]),
    /// `quaternion`: w, x, y, z (FRD to NED).
    Quaternion([f64; 4]),
}

/// One JSON reply, decoded (ArduPilot's frames and units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JsonState {
    /// Physics time, s.
    pub timestamp: f64,
    /// Body rates, FRD, rad/s.
    pub gyro: [f64; 3],
    /// Specific force, FRD, m/s^2.
    pub accel_body: [f64; 3],
    /// Position from the physics' origin, NED, m.
    pub position: [f64; 3],
    /// Velocity, NED, m/s.
    pub velocity: [f64; 3],
    /// Attitude.
    pub attitude: Attitude,
}

/// Why a reply was dropped as bad.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Not a JSON object (or not UTF-8, or empty).
    #[error("not a JSON object: {what} at byte {at}")]
    Json {
        /// What is wrong.
        what: &'static str,
        /// Where, bytes from the start of the datagram.
        at: usize,
    },
    /// A required field is absent.
    #[error("required field `{0}` is missing")]
    Missing(&'static str),
    /// A field has the wrong type or length.
    #[error("field `{0}` has the wrong type (numbers: one, or an array of 3; quaternion 4)")]
    Type(&'static str),
    /// A field holds a number out of f64's range (it would be infinite).
    #[error("field `{0}` is not finite")]
    NonFinite(&'static str),
    /// The quaternion has zero norm.
    #[error("field `quaternion` has zero norm")]
    Quaternion,
}

/// Decodes one reply datagram: a JSON object, with surrounding whitespace (ArduPilot's
/// newlines); when the datagram holds several lines, the last one that is an object.
/// Allocates nothing, on success or on error.
pub fn decode_state(buf: &[u8]) -> Result<JsonState, DecodeError> {
    let text = std::str::from_utf8(buf).map_err(|e| DecodeError::Json {
        what: "not UTF-8",
        at: e.valid_up_to(),
    })?;
    let offset = |part: &str| part.as_ptr() as usize - text.as_ptr() as usize;
    let whole = text.trim();
    let fields = match document(whole) {
        Ok(f) => f,
        Err(e) => text
            .lines()
            .rev()
            .map(str::trim)
            .filter(|l| l.starts_with('{'))
            .find_map(|l| document(l).ok())
            .ok_or(DecodeError::Json {
                what: e.what,
                at: offset(whole) + e.at,
            })?,
    };
    let Some(fields) = fields else {
        return Err(DecodeError::Json {
            what: "not an object",
            at: offset(whole),
        });
    };
    fields.judge()
}

/// A field's value as read, before it is judged.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Read<T> {
    /// The field is not there.
    Absent,
    /// Not a number (or not an array of numbers of the right length).
    WrongType,
    /// A number out of range.
    NonFinite,
    /// The value.
    Value(T),
}

impl<T> Read<T> {
    fn get(self, name: &'static str) -> Result<T, DecodeError> {
        match self {
            Read::Absent => Err(DecodeError::Missing(name)),
            Read::WrongType => Err(DecodeError::Type(name)),
            Read::NonFinite => Err(DecodeError::NonFinite(name)),
            Read::Value(v) => Ok(v),
        }
    }
}

/// `imu`'s fields.
#[derive(Debug, Clone, Copy)]
struct Imu {
    gyro: Read<[f64; 3]>,
    accel_body: Read<[f64; 3]>,
}

/// The fields the bridge reads, as found in one object.
#[derive(Debug, Clone, Copy)]
struct Fields {
    timestamp: Read<f64>,
    imu: Read<Imu>,
    position: Read<[f64; 3]>,
    velocity: Read<[f64; 3]>,
    attitude: Read<[f64; 3]>,
    quaternion: Read<[f64; 4]>,
}

impl Fields {
    /// The reply, or the first fault, judged in a fixed order: `imu`, the attitude
    /// (`quaternion` if present, else `attitude`), `timestamp`, `imu.gyro`,
    /// `imu.accel_body`, `position`, `velocity`.
    fn judge(self) -> Result<JsonState, DecodeError> {
        let imu = self.imu.get("imu")?;
        let attitude = match (self.quaternion, self.attitude) {
            (Read::Absent, Read::Absent) => return Err(DecodeError::Missing("attitude")),
            (Read::Absent, a) => Attitude::Euler(a.get("attitude")?),
            (q, _) => {
                let q = q.get("quaternion")?;
                let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
                if n < 1e-9 {
                    return Err(DecodeError::Quaternion);
                }
                Attitude::Quaternion(q)
            }
        };
        Ok(JsonState {
            timestamp: self.timestamp.get("timestamp")?,
            gyro: imu.gyro.get("imu.gyro")?,
            accel_body: imu.accel_body.get("imu.accel_body")?,
            position: self.position.get("position")?,
            velocity: self.velocity.get("velocity")?,
            attitude,
        })
    }
}

/// A JSON syntax error: what, at which byte of the text scanned.
#[derive(Debug, Clone, Copy)]
struct Syntax {
    what: &'static str,
    at: usize,
}

type Syn<T> = Result<T, Syntax>;

/// `text` as one JSON value: the fields of an object (`None` for a value that is not an
/// object), or the first syntax error.
fn document(text: &str) -> Syn<Option<Fields>> {
    let mut s = Scan {
        text,
        b: text.as_bytes(),
        at: 0,
        depth: MAX_DEPTH,
    };
    s.ws();
    let fields = if s.peek() == Some(b'{') {
        Some(s.top()?)
    } else {
        s.skip_value()?;
        None
    };
    s.ws();
    if s.at != s.b.len() {
        return Err(s.err("trailing characters"));
    }
    Ok(fields)
}

/// Containers open at once before a value is refused (serde_json's recursion limit).
const MAX_DEPTH: u8 = 128;

/// The longest key the bridge reads, bytes (`accel_body`, `quaternion`).
const KEY_MAX: usize = 16;

/// An object key, unescaped into a fixed buffer; a key longer than [`KEY_MAX`] or with
/// non-ASCII characters is none the bridge reads, and is marked so.
struct Key {
    b: [u8; KEY_MAX],
    len: usize,
    foreign: bool,
}

impl Key {
    fn new() -> Self {
        Key {
            b: [0; KEY_MAX],
            len: 0,
            foreign: false,
        }
    }
    fn push(&mut self, c: u8) {
        if c >= 0x80 || self.len == KEY_MAX {
            self.foreign = true;
        } else {
            self.b[self.len] = c;
            self.len += 1;
        }
    }
    fn is(&self, name: &str) -> bool {
        !self.foreign && &self.b[..self.len] == name.as_bytes()
    }
}

struct Scan<'a> {
    text: &'a str,
    b: &'a [u8],
    at: usize,
    depth: u8,
}

impl Scan<'_> {
    fn err(&self, what: &'static str) -> Syntax {
        Syntax { what, at: self.at }
    }

    fn peek(&self) -> Option<u8> {
        self.b.get(self.at).copied()
    }

    fn next(&mut self) -> Syn<u8> {
        let c = self.peek().ok_or(self.err("unexpected end"))?;
        self.at += 1;
        Ok(c)
    }

    /// Skips JSON whitespace (space, tab, newline, carriage return only).
    fn ws(&mut self) {
        while matches!(self.peek(), Some(b' ' | b'\t' | b'\n' | b'\r')) {
            self.at += 1;
        }
    }

    fn expect(&mut self, c: u8, what: &'static str) -> Syn<()> {
        self.ws();
        if self.peek() == Some(c) {
            self.at += 1;
            Ok(())
        } else {
            Err(self.err(what))
        }
    }

    fn enter(&mut self) -> Syn<()> {
        self.depth -= 1;
        if self.depth == 0 {
            return Err(self.err("nested too deep"));
        }
        Ok(())
    }

    fn leave(&mut self) {
        self.depth += 1;
    }

    /// The members of the object starting here: `member` reads each one's value (after
    /// the colon) given its key.
    fn object(&mut self, mut member: impl FnMut(&mut Self, &Key) -> Syn<()>) -> Syn<()> {
        self.expect(b'{', "expected `{`")?;
        self.enter()?;
        self.ws();
        if self.peek() == Some(b'}') {
            self.at += 1;
            self.leave();
            return Ok(());
        }
        loop {
            self.ws();
            if self.peek() != Some(b'"') {
                return Err(self.err("key must be a string"));
            }
            let mut key = Key::new();
            self.string(Some(&mut key))?;
            self.expect(b':', "expected `:`")?;
            self.ws();
            member(self, &key)?;
            self.ws();
            match self.next()? {
                b',' => continue,
                b'}' => break,
                _ => {
                    self.at -= 1;
                    return Err(self.err("expected `,` or `}`"));
                }
            }
        }
        self.leave();
        Ok(())
    }

    /// The elements of the array starting here: `element` reads each one given its index.
    /// Returns the number of elements.
    fn array(&mut self, mut element: impl FnMut(&mut Self, usize) -> Syn<()>) -> Syn<usize> {
        self.expect(b'[', "expected `[`")?;
        self.enter()?;
        self.ws();
        let mut n = 0;
        if self.peek() == Some(b']') {
            self.at += 1;
            self.leave();
            return Ok(0);
        }
        loop {
            self.ws();
            element(self, n)?;
            n += 1;
            self.ws();
            match self.next()? {
                b',' => continue,
                b']' => break,
                _ => {
                    self.at -= 1;
                    return Err(self.err("expected `,` or `]`"));
                }
            }
        }
        self.leave();
        Ok(n)
    }

    /// The string starting here (at its quote), validated; its unescaped bytes go to
    /// `key` if given.
    fn string(&mut self, mut key: Option<&mut Key>) -> Syn<()> {
        self.at += 1;
        loop {
            let c = self.next()?;
            match c {
                b'"' => return Ok(()),
                b'\\' => {
                    let e = self.next()?;
                    let plain = match e {
                        b'"' => b'"',
                        b'\\' => b'\\',
                        b'/' => b'/',
                        b'b' => 0x08,
                        b'f' => 0x0c,
                        b'n' => b'\n',
                        b'r' => b'\r',
                        b't' => b'\t',
                        b'u' => {
                            let cp = self.unicode_escape()?;
                            // Only ASCII keys are read: anything else is pushed as a
                            // byte that matches none.
                            u8::try_from(cp).unwrap_or(0x80)
                        }
                        _ => {
                            self.at -= 1;
                            return Err(self.err("invalid escape"));
                        }
                    };
                    if let Some(k) = key.as_deref_mut() {
                        k.push(plain);
                    }
                }
                0x00..=0x1f => {
                    self.at -= 1;
                    return Err(self.err("control character in a string"));
                }
                _ => {
                    if let Some(k) = key.as_deref_mut() {
                        k.push(c);
                    }
                }
            }
        }
    }

    /// Four hex digits.
    fn hex4(&mut self) -> Syn<u32> {
        let mut n = 0;
        for _ in 0..4 {
            let d = char::from(self.next()?).to_digit(16).ok_or(Syntax {
                what: "invalid hex escape",
                at: self.at - 1,
            })?;
            n = n * 16 + d;
        }
        Ok(n)
    }

    /// A `\u` escape (after the `u`), a surrogate pair taken whole: the code point.
    fn unicode_escape(&mut self) -> Syn<u32> {
        let n = self.hex4()?;
        match n {
            0xDC00..=0xDFFF => Err(self.err("lone trailing surrogate")),
            0xD800..=0xDBFF => {
                if self.next()? != b'\\' || self.next()? != b'u' {
                    return Err(self.err("lone leading surrogate"));
                }
                let n2 = self.hex4()?;
                if !(0xDC00..=0xDFFF).contains(&n2) {
                    return Err(self.err("lone leading surrogate"));
                }
                Ok((((n - 0xD800) << 10) | (n2 - 0xDC00)) + 0x1_0000)
            }
            _ => Ok(n),
        }
    }

    /// The number starting here (at `-` or a digit): its grammar checked, its value read
    /// (infinite if out of f64's range).
    fn number(&mut self) -> Syn<f64> {
        let start = self.at;
        let digits = |s: &mut Self| {
            let from = s.at;
            while s.peek().is_some_and(|c| c.is_ascii_digit()) {
                s.at += 1;
            }
            if s.at == from {
                Err(s.err("invalid number"))
            } else {
                Ok(())
            }
        };
        if self.peek() == Some(b'-') {
            self.at += 1;
        }
        match self.peek() {
            Some(b'0') => self.at += 1,
            Some(b'1'..=b'9') => digits(self)?,
            _ => return Err(self.err("invalid number")),
        }
        if self.peek() == Some(b'.') {
            self.at += 1;
            digits(self)?;
        }
        if matches!(self.peek(), Some(b'e' | b'E')) {
            self.at += 1;
            if matches!(self.peek(), Some(b'+' | b'-')) {
                self.at += 1;
            }
            digits(self)?;
        }
        // ASCII only between `start` and `at`: a valid slice of the text, and a float
        // literal the standard parser reads.
        self.text
            .get(start..self.at)
            .and_then(|t| t.parse::<f64>().ok())
            .ok_or(Syntax {
                what: "invalid number",
                at: start,
            })
    }

    /// Skips the value starting here (after whitespace), checking its syntax.
    fn skip_value(&mut self) -> Syn<()> {
        match self.peek() {
            Some(b'{') => self.object(|s, _| s.skip_value()),
            Some(b'[') => self.array(|s, _| s.skip_value()).map(|_| ()),
            Some(b'"') => self.string(None),
            Some(b'-' | b'0'..=b'9') => {
                let at = self.at;
                if self.number()?.is_finite() {
                    Ok(())
                } else {
                    // As a JSON parser refuses it: out of range is bad JSON, except in a
                    // field the bridge reads, where it is that field's fault.
                    Err(Syntax {
                        what: "number out of range",
                        at,
                    })
                }
            }
            Some(b't') => self.literal("true"),
            Some(b'f') => self.literal("false"),
            Some(b'n') => self.literal("null"),
            Some(_) => Err(self.err("expected a value")),
            None => Err(self.err("unexpected end")),
        }
    }

    fn literal(&mut self, word: &'static str) -> Syn<()> {
        if self.b[self.at..].starts_with(word.as_bytes()) {
            self.at += word.len();
            Ok(())
        } else {
            Err(self.err("expected a value"))
        }
    }

    /// A field that holds one number.
    fn read_number(&mut self) -> Syn<Read<f64>> {
        if !matches!(self.peek(), Some(b'-' | b'0'..=b'9')) {
            self.skip_value()?;
            return Ok(Read::WrongType);
        }
        let x = self.number()?;
        Ok(if x.is_finite() {
            Read::Value(x)
        } else {
            Read::NonFinite
        })
    }

    /// A field that holds an array of `N` numbers: the wrong length is the wrong type;
    /// else the first element that is not a finite number is the fault.
    fn read_array<const N: usize>(&mut self) -> Syn<Read<[f64; N]>> {
        if self.peek() != Some(b'[') {
            self.skip_value()?;
            return Ok(Read::WrongType);
        }
        let mut out = [0.0; N];
        let mut fault: Option<Read<[f64; N]>> = None;
        let n = self.array(|s, i| {
            let x = s.read_number()?;
            let f = match x {
                Read::Value(v) => {
                    if let Some(o) = out.get_mut(i) {
                        *o = v;
                    }
                    return Ok(());
                }
                Read::NonFinite => Read::NonFinite,
                _ => Read::WrongType,
            };
            fault.get_or_insert(f);
            Ok(())
        })?;
        Ok(match fault {
            _ if n != N => Read::WrongType,
            Some(f) => f,
            None => Read::Value(out),
        })
    }

    /// `imu`: an object with `gyro` and `accel_body`.
    fn read_imu(&mut self) -> Syn<Read<Imu>> {
        if self.peek() != Some(b'{') {
            self.skip_value()?;
            return Ok(Read::WrongType);
        }
        let mut imu = Imu {
            gyro: Read::Absent,
            accel_body: Read::Absent,
        };
        self.object(|s, k| {
            if k.is("gyro") {
                imu.gyro = s.read_array()?;
            } else if k.is("accel_body") {
                imu.accel_body = s.read_array()?;
            } else {
                s.skip_value()?;
            }
            Ok(())
        })?;
        Ok(Read::Value(imu))
    }

    /// The reply's top-level object.
    fn top(&mut self) -> Syn<Fields> {
        let mut f = Fields {
            timestamp: Read::Absent,
            imu: Read::Absent,
            position: Read::Absent,
            velocity: Read::Absent,
            attitude: Read::Absent,
            quaternion: Read::Absent,
        };
        self.object(|s, k| {
            if k.is("timestamp") {
                f.timestamp = s.read_number()?;
            } else if k.is("imu") {
                f.imu = s.read_imu()?;
            } else if k.is("position") {
                f.position = s.read_array()?;
            } else if k.is("velocity") {
                f.velocity = s.read_array()?;
            } else if k.is("attitude") {
                f.attitude = s.read_array()?;
            } else if k.is("quaternion") {
                f.quaternion = s.read_array()?;
            } else {
                s.skip_value()?;
            }
            Ok(())
        })?;
        Ok(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEAD: &str =
        r#""imu":{"gyro":[0,0,0],"accel_body":[0,0,0]},"position":[0,0,0],"velocity":[0,0,0]"#;

    fn with(rest: &str) -> String {
        format!("{{{HEAD},{rest}}}")
    }

    #[test]
    fn each_error_class() {
        let d = |s: &str| decode_state(s.as_bytes());
        assert_eq!(d("{}"), Err(DecodeError::Missing("imu")));
        assert_eq!(
            d(r#"{"imu":[1]}"#),
            Err(DecodeError::Type("imu")),
            "imu must be an object"
        );
        assert_eq!(
            d(&with(r#""timestamp":1"#)),
            Err(DecodeError::Missing("attitude"))
        );
        assert_eq!(
            d(&with(r#""timestamp":"x","attitude":[0,0,0]"#)),
            Err(DecodeError::Type("timestamp"))
        );
        assert_eq!(
            d(&with(r#""timestamp":1,"attitude":[0,0]"#)),
            Err(DecodeError::Type("attitude"))
        );
        assert_eq!(
            d(&with(r#""timestamp":1,"attitude":[0,null,1e999]"#)),
            Err(DecodeError::Type("attitude")),
            "the first bad element decides"
        );
        assert_eq!(
            d(&with(r#""timestamp":1,"attitude":[0,1e999,null]"#)),
            Err(DecodeError::NonFinite("attitude"))
        );
        assert_eq!(
            d(&with(r#""timestamp":-1e400,"attitude":[0,0,0]"#)),
            Err(DecodeError::NonFinite("timestamp"))
        );
        assert_eq!(
            d(&with(
                r#""timestamp":1,"quaternion":[0,0,0,0],"attitude":[0,0,0]"#
            )),
            Err(DecodeError::Quaternion)
        );
        assert!(matches!(
            d(&with(r#""timestamp":NaN,"attitude":[0,0,0]"#)),
            Err(DecodeError::Json { .. })
        ));
        assert!(matches!(
            d("[1,2]"),
            Err(DecodeError::Json {
                what: "not an object",
                ..
            })
        ));
        assert!(matches!(d(""), Err(DecodeError::Json { .. })));
        assert!(matches!(
            decode_state(b"{\xff}"),
            Err(DecodeError::Json {
                what: "not UTF-8",
                at: 1
            })
        ));
    }

    #[test]
    fn syntax_is_strict() {
        let ok = with(r#""timestamp":1,"attitude":[0,0,0]"#);
        assert!(decode_state(ok.as_bytes()).is_ok());
        for bad in [
            r#""timestamp":01,"attitude":[0,0,0]"#,
            r#""timestamp":1.,"attitude":[0,0,0]"#,
            r#""timestamp":.5,"attitude":[0,0,0]"#,
            r#""timestamp":+1,"attitude":[0,0,0]"#,
            r#""timestamp":1,"attitude":[0,0,0,]"#,
            r#""timestamp":1,"attitude":[0,0,0],"#,
            r#""timestamp":1,"attitude":[0,0,0],"x":"\uDC00""#,
            r#""timestamp":1,"attitude":[0,0,0],"x":"\uD800x""#,
            r#""timestamp":1,"attitude":[0,0,0],"x":"\q""#,
            "\"timestamp\":1,\"attitude\":[0,0,0],\"x\":\"\t\"",
            r#""timestamp":1,"attitude":[0,0,0],"x":tru"#,
            r#""timestamp":1,"attitude":[0,0,0],1:2"#,
        ] {
            let t = with(bad);
            assert!(
                matches!(decode_state(t.as_bytes()), Err(DecodeError::Json { .. })),
                "accepted {t}"
            );
        }
        let deep = format!("{}{}", "[".repeat(127), "]".repeat(127));
        let t = with(&format!(r#""timestamp":1,"attitude":[0,0,0],"x":{deep}"#));
        assert!(matches!(
            decode_state(t.as_bytes()),
            Err(DecodeError::Json {
                what: "nested too deep",
                ..
            })
        ));
        let deep = format!("{}{}", "[".repeat(126), "]".repeat(126));
        let t = with(&format!(r#""timestamp":1,"attitude":[0,0,0],"x":{deep}"#));
        assert!(decode_state(t.as_bytes()).is_ok(), "127 levels in all");
    }

    #[test]
    fn escaped_keys_duplicates_and_lines() {
        let t = with(r#""time\u0073tamp":3,"attitude":[0,0,0],"\ud83d\ude00":{"a":[1,"\"",{}]}"#);
        assert_eq!(decode_state(t.as_bytes()).map(|j| j.timestamp), Ok(3.0));
        let t = with(r#""timestamp":"x","timestamp":4,"attitude":[0,0,0]"#);
        assert_eq!(
            decode_state(t.as_bytes()).map(|j| j.timestamp),
            Ok(4.0),
            "the last key counts"
        );
        let two = format!(
            "{}\n{}\n",
            with(r#""timestamp":5,"attitude":[0,0,0]"#),
            with(r#""timestamp":6,"attitude":[0,0,0]"#)
        );
        assert_eq!(decode_state(two.as_bytes()).map(|j| j.timestamp), Ok(6.0));
        let cut = format!(
            "{}\n{}",
            with(r#""timestamp":7,"attitude":[0,0,0]"#),
            &with(r#""timestamp":8,"attitude":[0,0,0]"#)[..20]
        );
        assert_eq!(
            decode_state(cut.as_bytes()).map(|j| j.timestamp),
            Ok(7.0),
            "a truncated last line: the last whole object"
        );
        let s = decode_state(b" {\"timestamp\":-0, \"imu\" : {\"gyro\":[1.5e-3,2E2,-3],\"accel_body\":[0,0,-9.80665]},\r\n\"position\":[1,2,3],\"velocity\":[4,5,6],\"attitude\":[0.1,0.2,0.3]}\n")
            .expect("decodes");
        assert!(s.timestamp == 0.0 && s.timestamp.is_sign_negative());
        assert_eq!(s.gyro, [1.5e-3, 200.0, -3.0]);
        assert_eq!(s.accel_body, [0.0, 0.0, -9.80665]);
        assert_eq!(s.attitude, Attitude::Euler([0.1, 0.2, 0.3]));
    }
}
