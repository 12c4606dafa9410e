//! `--set KEY=VALUE`: an override of one scenario key by its dotted TOML path.

/// The most parts of a `--set` key; the deepest scenario key has 4 (`reference.sine.0.amplitude`).
pub const MAX_KEY_PARTS: usize = 8;

/// One `--set KEY=VALUE`: `KEY` a dotted TOML path (array elements by index), `VALUE` a TOML
/// value, a bare word taken as a string, or `none` to remove an optional key.
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    pub path: Vec<String>,
    pub value: Option<toml::Value>,
    raw: String,
}

impl std::fmt::Display for Override {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.raw)
    }
}

impl std::str::FromStr for Override {
    type Err = String;
    fn from_str(raw: &str) -> Result<Self, String> {
        let (key, value) = raw.split_once('=').ok_or_else(|| format!("`{raw}`: expected KEY=VALUE"))?;
        let key = key.trim();
        let path: Vec<String> = key.split('.').map(|p| p.trim().to_string()).collect();
        if path.iter().any(|p| p.is_empty()) {
            return Err(format!("`{raw}`: empty part in key `{key}`"));
        }
        if path.len() > MAX_KEY_PARTS {
            return Err(format!("the key has {} parts, a scenario key at most {MAX_KEY_PARTS}", path.len()));
        }
        let value = value.trim();
        let value = if value == "none" {
            None
        } else {
            let parsed = format!("v = {value}").parse::<toml::Table>().ok().and_then(|mut t| t.remove("v"));
            Some(parsed.unwrap_or_else(|| toml::Value::String(value.to_string())))
        };
        Ok(Override { path, value, raw: raw.to_string() })
    }
}

impl Override {
    /// Sets this key in `root`, or says why it cannot be.
    pub(super) fn apply(&self, root: &mut toml::Table) -> Result<(), String> {
        let mut doc = toml::Value::Table(std::mem::take(root));
        let result = set_path(&mut doc, &self.path, "", &self.value);
        if let toml::Value::Table(t) = doc {
            *root = t;
        }
        result
    }
}

/// Sets (or with `None` removes) the value at `path` below `node`, whose own path is `at`.
fn set_path(
    node: &mut toml::Value,
    path: &[String],
    at: &str,
    value: &Option<toml::Value>,
) -> Result<(), String> {
    let (head, rest) = path.split_first().expect("a key has at least one part");
    let here = if at.is_empty() { head.clone() } else { format!("{at}.{head}") };
    match node {
        toml::Value::Table(t) => {
            if rest.is_empty() {
                match value {
                    Some(v) => t.insert(head.clone(), v.clone()),
                    None => t.remove(head),
                };
                return Ok(());
            }
            let child = t.entry(head.clone()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
            set_path(child, rest, &here, value)
        }
        toml::Value::Array(items) => {
            let len = items.len();
            let item = head
                .parse::<usize>()
                .ok()
                .and_then(|i| items.get_mut(i))
                .ok_or_else(|| format!("`{at}` is an array of {len}: `{head}` is not an index in it"))?;
            if rest.is_empty() {
                *item = value.clone().ok_or_else(|| format!("`{here}` cannot be removed"))?;
                return Ok(());
            }
            set_path(item, rest, &here, value)
        }
        _ => Err(format!("`{at}` is a value, not a table")),
    }
}
