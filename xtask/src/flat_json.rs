//! Just enough JSON to read one flat object of numbers and strings, as the benchmarks print.
//! (The benchmark binaries print flat objects; `serde_json` reads the nested ones.)

/// The value of `key` in a flat JSON object, as raw text (strings without their quotes).
pub fn field(object: &str, key: &str) -> Option<String> {
    let needle = format!("\"{key}\"");
    let start = object.find(&needle)? + needle.len();
    let rest = object[start..].trim_start().strip_prefix(':')?.trim_start();
    if let Some(s) = rest.strip_prefix('"') {
        return s.find('"').map(|end| s[..end].to_string());
    }
    let end = rest.find([',', '}']).unwrap_or(rest.len());
    Some(rest[..end].trim().to_string())
}

/// The numeric value of `key`, if present and a number.
pub fn number(object: &str, key: &str) -> Option<f64> {
    field(object, key)?.parse().ok()
}

/// The last line of `text` that looks like a JSON object.
pub fn last_object(text: &str) -> Option<&str> {
    text.lines()
        .rev()
        .map(str::trim)
        .find(|l| l.starts_with('{') && l.ends_with('}'))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_numbers_and_strings() {
        let o = r#"{"peer": "pytorch 2.1", "d": 512, "train_samples_per_s": 113.7}"#;
        assert_eq!(field(o, "peer").as_deref(), Some("pytorch 2.1"));
        assert_eq!(number(o, "d"), Some(512.0));
        assert_eq!(number(o, "train_samples_per_s"), Some(113.7));
        assert_eq!(number(o, "missing"), None);
    }

    #[test]
    fn finds_the_last_object_line() {
        let text = "noise\n{\"a\": 1}\nmore\n{\"b\": 2}\ntrailing";
        assert_eq!(last_object(text), Some("{\"b\": 2}"));
    }
}
