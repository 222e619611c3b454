//! A message as JSON with every float written as text, for the recording's
//! `<key>/nonfinite` channels: JSON has no NaN or infinity (serde_json writes them as
//! `null`, which a `"type": "number"` schema rejects), so a message holding one is
//! written there with each float a string: `"NaN"`, `"Infinity"`, `"-Infinity"`, or
//! the shortest decimal that reads back to the same bits (`"0.25"`, `"1e300"`).
//! JavaScript's `Number()` and Python's `float()` read all of them.
//!
//! [`to_value`] is a serde serializer producing a `serde_json::Value`; [`schema`]
//! turns a message's JSON Schema into the schema of that form.

use serde::ser::{self, Serialize};
use serde_json::{Map, Value};

/// The text of a float: shortest round trip, exponent form for large and small
/// magnitudes; the JavaScript names of the non-finite values.
pub fn float_text(v: f64) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v.is_infinite() {
        if v > 0.0 { "Infinity" } else { "-Infinity" }.into()
    } else {
        // Rust's Debug form is the shortest that reads back exactly, with an exponent
        // below 1e-5 and from 1e16 on.
        format!("{v:?}")
    }
}

/// What a float written as text looks like, for the schemas.
pub const FLOAT_TEXT_PATTERN: &str = r"^(NaN|-?Infinity|-?[0-9]+(\.[0-9]+)?(e-?[0-9]+)?)$";

/// `value` as JSON with every float as [`float_text`].
pub fn to_value<T: Serialize + ?Sized>(value: &T) -> Result<Value, Error> {
    value.serialize(TextFloats)
}

/// The schema of [`to_value`]'s form of a message whose JSON Schema is `schema`: every
/// `"type": "number"` is a string of [`FLOAT_TEXT_PATTERN`].
pub fn schema(doc: &mut Value) {
    match doc {
        Value::Object(m) => {
            if m.get("type").and_then(Value::as_str) == Some("number") {
                m.insert("type".into(), "string".into());
                m.remove("format");
                m.insert("pattern".into(), FLOAT_TEXT_PATTERN.into());
            }
            for v in m.values_mut() {
                schema(v);
            }
        }
        Value::Array(a) => a.iter_mut().for_each(schema),
        _ => {}
    }
}

#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct Error(String);

impl ser::Error for Error {
    fn custom<T: std::fmt::Display>(msg: T) -> Self {
        Self(msg.to_string())
    }
}

struct TextFloats;

/// A sequence or map being serialized.
struct Seq(Vec<Value>, Option<&'static str>);
struct Obj(Map<String, Value>, Option<String>, Option<&'static str>);

fn tagged(variant: Option<&'static str>, v: Value) -> Value {
    match variant {
        Some(name) => Value::Object(Map::from_iter([(name.to_owned(), v)])),
        None => v,
    }
}

impl ser::Serializer for TextFloats {
    type Ok = Value;
    type Error = Error;
    type SerializeSeq = Seq;
    type SerializeTuple = Seq;
    type SerializeTupleStruct = Seq;
    type SerializeTupleVariant = Seq;
    type SerializeMap = Obj;
    type SerializeStruct = Obj;
    type SerializeStructVariant = Obj;

    fn serialize_bool(self, v: bool) -> Result<Value, Error> {
        Ok(v.into())
    }
    fn serialize_i8(self, v: i8) -> Result<Value, Error> {
        Ok(v.into())
    }
    fn serialize_i16(self, v: i16) -> Result<Value, Error> {
        Ok(v.into())
    }
    fn serialize_i32(self, v: i32) -> Result<Value, Error> {
        Ok(v.into())
    }
    fn serialize_i64(self, v: i64) -> Result<Value, Error> {
        Ok(v.into())
    }
    fn serialize_u8(self, v: u8) -> Result<Value, Error> {
        Ok(v.into())
    }
    fn serialize_u16(self, v: u16) -> Result<Value, Error> {
        Ok(v.into())
    }
    fn serialize_u32(self, v: u32) -> Result<Value, Error> {
        Ok(v.into())
    }
    fn serialize_u64(self, v: u64) -> Result<Value, Error> {
        Ok(v.into())
    }
    fn serialize_f32(self, v: f32) -> Result<Value, Error> {
        Ok(Value::String(if v.is_finite() { format!("{v:?}") } else { float_text(f64::from(v)) }))
    }
    fn serialize_f64(self, v: f64) -> Result<Value, Error> {
        Ok(Value::String(float_text(v)))
    }
    fn serialize_char(self, v: char) -> Result<Value, Error> {
        Ok(v.to_string().into())
    }
    fn serialize_str(self, v: &str) -> Result<Value, Error> {
        Ok(v.into())
    }
    fn serialize_bytes(self, v: &[u8]) -> Result<Value, Error> {
        Ok(Value::Array(v.iter().map(|&b| b.into()).collect()))
    }
    fn serialize_none(self) -> Result<Value, Error> {
        Ok(Value::Null)
    }
    fn serialize_some<T: Serialize + ?Sized>(self, v: &T) -> Result<Value, Error> {
        v.serialize(self)
    }
    fn serialize_unit(self) -> Result<Value, Error> {
        Ok(Value::Null)
    }
    fn serialize_unit_struct(self, _: &'static str) -> Result<Value, Error> {
        Ok(Value::Null)
    }
    fn serialize_unit_variant(self, _: &'static str, _: u32, variant: &'static str) -> Result<Value, Error> {
        Ok(variant.into())
    }
    fn serialize_newtype_struct<T: Serialize + ?Sized>(self, _: &'static str, v: &T) -> Result<Value, Error> {
        v.serialize(self)
    }
    fn serialize_newtype_variant<T: Serialize + ?Sized>(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
        v: &T,
    ) -> Result<Value, Error> {
        Ok(tagged(Some(variant), v.serialize(self)?))
    }
    fn serialize_seq(self, len: Option<usize>) -> Result<Seq, Error> {
        Ok(Seq(Vec::with_capacity(len.unwrap_or(0)), None))
    }
    fn serialize_tuple(self, len: usize) -> Result<Seq, Error> {
        self.serialize_seq(Some(len))
    }
    fn serialize_tuple_struct(self, _: &'static str, len: usize) -> Result<Seq, Error> {
        self.serialize_seq(Some(len))
    }
    fn serialize_tuple_variant(self, _: &'static str, _: u32, variant: &'static str, len: usize) -> Result<Seq, Error> {
        Ok(Seq(Vec::with_capacity(len), Some(variant)))
    }
    fn serialize_map(self, _: Option<usize>) -> Result<Obj, Error> {
        Ok(Obj(Map::new(), None, None))
    }
    fn serialize_struct(self, _: &'static str, _: usize) -> Result<Obj, Error> {
        Ok(Obj(Map::new(), None, None))
    }
    fn serialize_struct_variant(self, _: &'static str, _: u32, variant: &'static str, _: usize) -> Result<Obj, Error> {
        Ok(Obj(Map::new(), None, Some(variant)))
    }
}

macro_rules! seq_impl {
    ($trait:ident, $method:ident) => {
        impl ser::$trait for Seq {
            type Ok = Value;
            type Error = Error;
            fn $method<T: Serialize + ?Sized>(&mut self, v: &T) -> Result<(), Error> {
                self.0.push(v.serialize(TextFloats)?);
                Ok(())
            }
            fn end(self) -> Result<Value, Error> {
                Ok(tagged(self.1, Value::Array(self.0)))
            }
        }
    };
}
seq_impl!(SerializeSeq, serialize_element);
seq_impl!(SerializeTuple, serialize_element);
seq_impl!(SerializeTupleStruct, serialize_field);
seq_impl!(SerializeTupleVariant, serialize_field);

impl ser::SerializeMap for Obj {
    type Ok = Value;
    type Error = Error;
    fn serialize_key<T: Serialize + ?Sized>(&mut self, k: &T) -> Result<(), Error> {
        self.1 = Some(match k.serialize(TextFloats)? {
            Value::String(s) => s,
            other => other.to_string(),
        });
        Ok(())
    }
    fn serialize_value<T: Serialize + ?Sized>(&mut self, v: &T) -> Result<(), Error> {
        let key = self.1.take().ok_or_else(|| Error("a map value without its key".into()))?;
        self.0.insert(key, v.serialize(TextFloats)?);
        Ok(())
    }
    fn end(self) -> Result<Value, Error> {
        Ok(Value::Object(self.0))
    }
}

macro_rules! struct_impl {
    ($trait:ident) => {
        impl ser::$trait for Obj {
            type Ok = Value;
            type Error = Error;
            fn serialize_field<T: Serialize + ?Sized>(&mut self, k: &'static str, v: &T) -> Result<(), Error> {
                self.0.insert(k.to_owned(), v.serialize(TextFloats)?);
                Ok(())
            }
            fn end(self) -> Result<Value, Error> {
                Ok(tagged(self.2, Value::Object(self.0)))
            }
        }
    };
}
struct_impl!(SerializeStruct);
struct_impl!(SerializeStructVariant);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_float_reads_back_to_its_bits_and_the_rest_is_serde_jsons() {
        for v in [0.0, -0.0, 0.25, 0.1, 1e300, -1e-300, 123456.789, f64::MIN_POSITIVE, 5e-324, f64::MAX] {
            let t = float_text(v);
            assert_eq!(t.parse::<f64>().unwrap().to_bits(), v.to_bits(), "{t}");
            assert!(regex_lite_match(&t), "{t} does not match the pattern");
            assert!(t.len() <= 24, "{t}");
        }
        for (v, t) in [(f64::NAN, "NaN"), (f64::INFINITY, "Infinity"), (f64::NEG_INFINITY, "-Infinity")] {
            assert_eq!(float_text(v), t);
            assert!(regex_lite_match(t));
        }
        let sender = proto::SenderId { role: proto::Role::Controller, instance: 7 };
        let m = proto::WheelCommand {
            header: proto::Header { seq: 3, stamp_ns: 9, clock: proto::ClockKind::Sim, sender },
            state_seq: 3,
            wheels: proto::WheelSpeeds { right_rad_s: f64::NAN, left_rad_s: 2.5 },
        };
        let text = to_value(&m).unwrap();
        let plain = serde_json::to_value(m).unwrap();
        assert_eq!(text["wheels"]["right_rad_s"], "NaN");
        assert_eq!(text["wheels"]["left_rad_s"], "2.5");
        assert_eq!(text["header"], plain["header"], "integers, strings and enums as serde_json writes them");
        let keys = |v: &Value| v.as_object().unwrap().keys().cloned().collect::<Vec<_>>();
        assert_eq!(keys(&text), keys(&plain), "fields in the same order");
    }

    /// [`FLOAT_TEXT_PATTERN`] by hand (no regex engine in the dependencies).
    fn regex_lite_match(t: &str) -> bool {
        let t = t.strip_prefix('-').unwrap_or(t);
        if t == "NaN" || t == "Infinity" {
            return true;
        }
        let (mantissa, exp) = t.split_once('e').unwrap_or((t, "0"));
        let exp = exp.strip_prefix('-').unwrap_or(exp);
        let (int, frac) = mantissa.split_once('.').unwrap_or((mantissa, "0"));
        let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
        digits(int) && digits(frac) && digits(exp)
    }

    #[test]
    fn the_schema_makes_every_number_a_float_text_and_keeps_the_rest() {
        let mut s = serde_json::json!({
            "type": "object",
            "required": ["a", "n"],
            "properties": {
                "a": { "type": "number", "format": "double" },
                "n": { "type": "integer", "format": "uint64", "minimum": 0 },
                "o": { "type": "object", "properties": { "b": { "type": "number" } } }
            }
        });
        schema(&mut s);
        assert_eq!(s["properties"]["a"], serde_json::json!({ "type": "string", "pattern": FLOAT_TEXT_PATTERN }));
        assert_eq!(s["properties"]["o"]["properties"]["b"]["type"], "string");
        assert_eq!(s["properties"]["n"]["type"], "integer");
        assert_eq!(s["required"], serde_json::json!(["a", "n"]));
    }
}
