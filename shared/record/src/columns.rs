//! A logged message as flat columns: the one naming `steadytip export` writes and the replay
//! instrument and `identify` read back.

use serde_json::Value;

/// Append `v` as (column, text) pairs: header fields bare, other nested fields `parent.name`,
/// arrays `name.0`, `name.1`, … (no brackets: column names go on command lines unquoted); a
/// logged `null` (a non-finite value) is `NaN`, a bool 0 or 1. Numbers print round-trip exact.
pub fn flatten_columns(prefix: &str, v: &Value, out: &mut Vec<(String, String)>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                let name = if prefix.is_empty() || prefix == "header" {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten_columns(&name, x, out);
            }
        }
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                flatten_columns(&format!("{prefix}.{i}"), x, out);
            }
        }
        Value::Null => out.push((prefix.to_string(), "NaN".into())),
        Value::Bool(b) => out.push((prefix.to_string(), u8::from(*b).to_string())),
        Value::Number(n) => out.push((prefix.to_string(), n.to_string())),
        Value::String(s) => out.push((prefix.to_string(), s.clone())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_fields_are_bare_arrays_indexed_null_is_nan() {
        let v = serde_json::json!({"header": {"seq": 3}, "a": [1.5, null], "ok": true});
        let mut out = Vec::new();
        flatten_columns("", &v, &mut out);
        let got: Vec<(&str, &str)> = out.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
        assert_eq!(
            got,
            [("seq", "3"), ("a.0", "1.5"), ("a.1", "NaN"), ("ok", "1")]
        );
    }
}
