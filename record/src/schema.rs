//! JSON Schemas, written by hand next to the structs they describe with
//! the few builders below, and [`conforms`], the check that keeps the two in
//! step (every message type's tests run it on a sample).
//!
//! Nested objects are written inline, not through `$ref`: Foxglove's own
//! schemas are, and every reader then understands them.

use serde_json::{Map, Value, json};

/// A named JSON Schema, as written to the file.
#[derive(Debug, Clone, PartialEq)]
pub struct Schema {
    /// The schema name: `foxglove.*` for the well-known ones Foxglove's
    /// panels recognise by it, `teleop.*` for ours.
    pub name: &'static str,
    /// The JSON Schema text.
    pub text: String,
}

impl Schema {
    /// A schema from its JSON value.
    pub fn new(name: &'static str, schema: &Value) -> Schema {
        Schema {
            name,
            text: schema.to_string(),
        }
    }

    /// Panics, naming the schema, the path and the value, unless `sample`
    /// serializes to a value that conforms: for tests of every record
    /// type against its schema.
    pub fn assert_conforms<T: serde::Serialize>(&self, sample: &T) {
        let value = serde_json::to_value(sample).unwrap_or(Value::Null);
        if let Err(e) = conforms(&self.value(), &value) {
            panic!("{}: {e}\n{value}", self.name);
        }
    }

    /// The schema as a JSON value.
    pub fn value(&self) -> Value {
        // `text` is always written from a `Value`, see `new`.
        serde_json::from_str(&self.text).unwrap_or(Value::Null)
    }
}

/// An object whose every property is required: `title` is the schema name.
pub fn object(title: &str, description: &str, fields: &[(&str, Value)]) -> Value {
    let properties: Map<String, Value> = fields.iter().map(|(k, v)| ((*k).to_owned(), v.clone())).collect();
    let required: Vec<&str> = fields.iter().map(|(k, _)| *k).collect();
    json!({
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": required,
    })
}

/// A number.
pub fn number(description: &str) -> Value {
    json!({ "type": "number", "description": description })
}

/// A non-negative integer.
pub fn count(description: &str) -> Value {
    json!({ "type": "integer", "minimum": 0, "description": description })
}

/// A string.
pub fn string(description: &str) -> Value {
    json!({ "type": "string", "description": description })
}

/// A boolean.
pub fn boolean(description: &str) -> Value {
    json!({ "type": "boolean", "description": description })
}

/// An array of `items`.
pub fn array(items: Value, description: &str) -> Value {
    json!({ "type": "array", "items": items, "description": description })
}

/// Exactly `n` numbers: a vector or a pose.
pub fn numbers(n: usize, description: &str) -> Value {
    json!({
        "type": "array",
        "items": { "type": "number" },
        "minItems": n,
        "maxItems": n,
        "description": description,
    })
}

/// `schema`, or `null`.
pub fn nullable(schema: Value) -> Value {
    let mut schema = schema;
    if let Some(kind) = schema.get("type").cloned()
        && let Some(object) = schema.as_object_mut()
    {
        object.insert("type".into(), json!([kind, "null"]));
    }
    schema
}

/// Whether `value` is what `schema` describes, in the subset the builders
/// above write: types (one or a list), `anyOf`, required properties and no others,
/// array items and lengths, integer minimums; an object
/// without `properties` takes any fields. The error names the path.
pub fn conforms(schema: &Value, value: &Value) -> Result<(), String> {
    check(schema, value, "$")
}

fn check(schema: &Value, value: &Value, at: &str) -> Result<(), String> {
    if let Some(options) = schema.get("anyOf").and_then(Value::as_array) {
        return match options.iter().any(|s| check(s, value, at).is_ok()) {
            true => Ok(()),
            false => Err(format!("{at}: matches none of the schema's alternatives")),
        };
    }
    let kinds: Vec<&str> = match schema.get("type") {
        Some(Value::String(k)) => vec![k.as_str()],
        Some(Value::Array(ks)) => ks.iter().filter_map(Value::as_str).collect(),
        _ => return Err(format!("{at}: the schema has no type")),
    };
    let kind = match value {
        Value::Null => "null",
        Value::Bool(_) => "boolean",
        Value::Number(n) if n.is_u64() || n.is_i64() => "integer",
        Value::Number(_) => "number",
        Value::String(_) => "string",
        Value::Array(_) => "array",
        Value::Object(_) => "object",
    };
    let fits = kinds.contains(&kind) || (kind == "integer" && kinds.contains(&"number"));
    if !fits {
        return Err(format!("{at}: {kind} where the schema says {kinds:?}"));
    }
    if let (Some(min), Some(n)) = (schema.get("minimum").and_then(Value::as_f64), value.as_f64())
        && n < min
    {
        return Err(format!("{at}: {n} is under the minimum {min}"));
    }
    match value {
        Value::Object(fields) => {
            // An object schema without properties is free-form.
            let Some(properties) = schema.get("properties").and_then(Value::as_object) else {
                return Ok(());
            };
            for name in schema.get("required").and_then(Value::as_array).into_iter().flatten() {
                let name = name.as_str().unwrap_or_default();
                if !fields.contains_key(name) {
                    return Err(format!("{at}: `{name}` is required but missing"));
                }
            }
            for (name, v) in fields {
                let Some(s) = properties.get(name) else {
                    return Err(format!("{at}: `{name}` is not in the schema"));
                };
                check(s, v, &format!("{at}.{name}"))?;
            }
        }
        Value::Array(items) => {
            let len = items.len() as u64;
            if schema.get("minItems").and_then(Value::as_u64).is_some_and(|m| len < m)
                || schema.get("maxItems").and_then(Value::as_u64).is_some_and(|m| len > m)
            {
                return Err(format!("{at}: {len} items is outside the schema's bounds"));
            }
            if let Some(s) = schema.get("items") {
                for (i, v) in items.iter().enumerate() {
                    check(s, v, &format!("{at}[{i}]"))?;
                }
            }
        }
        _ => {}
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conforms_finds_missing_extra_and_mistyped_fields() {
        let s = object(
            "t.T",
            "test",
            &[("a", number("a")), ("b", nullable(string("b"))), ("v", numbers(2, "v"))],
        );
        assert_eq!(conforms(&s, &json!({"a": 1, "b": null, "v": [1.0, 2.5]})), Ok(()));
        assert_eq!(conforms(&s, &json!({"a": 1.5, "b": "x", "v": [0, 0]})), Ok(()));
        let e = conforms(&s, &json!({"a": 1, "v": [1, 2]})).unwrap_err();
        assert!(e.contains("`b`"), "{e}");
        let e = conforms(&s, &json!({"a": 1, "b": null, "v": [1, 2], "c": 3})).unwrap_err();
        assert!(e.contains("`c`"), "{e}");
        let e = conforms(&s, &json!({"a": "1", "b": null, "v": [1, 2]})).unwrap_err();
        assert!(e.contains("$.a"), "{e}");
        let e = conforms(&s, &json!({"a": 1, "b": null, "v": [1]})).unwrap_err();
        assert!(e.contains("$.v"), "{e}");
        let e = conforms(&json!({"type": "integer", "minimum": 0}), &json!(-1)).unwrap_err();
        assert!(e.contains("minimum"), "{e}");
    }
}
