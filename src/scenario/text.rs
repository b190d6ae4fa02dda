//! Where in a scenario's text a field is: line and column for error messages.

/// 1-based line and column of a byte offset.
pub(crate) fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before
        .rsplit('\n')
        .next()
        .map(|l| l.chars().count())
        .unwrap_or(0)
        + 1;
    (line, column)
}

/// The line where a dotted field (`drone.mass_kg`, or `pid.horizontal.kp`) is set, from the TOML
/// parser's spans (headers, dotted keys and inline tables alike). A field left at its default
/// gets the line of the nearest enclosing table the file sets, or 0 when there is none.
pub(crate) fn find_field_line(text: &str, field: &str) -> usize {
    find_path_line(text, &field.split('.').collect::<Vec<_>>())
}

/// The line where the key path `parts` is set (a key may hold dots: `["grid", "set.a.b"]`), as
/// [`find_field_line`].
pub(crate) fn find_path_line(text: &str, parts: &[&str]) -> usize {
    let Ok(root) = toml::de::DeTable::parse(text) else {
        return 0;
    };
    let mut table = root.get_ref();
    let mut line = 0;
    for part in parts {
        // `team.formation_offsets_m[1]`: the array's line; `faults[0].drone`: into the first
        // `[[faults]]` table.
        let (name, index) = match part.split_once('[') {
            Some((name, rest)) => (name, rest.trim_end_matches(']').parse::<usize>().ok()),
            None => (*part, None),
        };
        let Some((key, value)) = table.iter().find(|(k, _)| &**k.get_ref() == name) else {
            return line;
        };
        line = line_column(text, key.span().start).0;
        let value = match (index, value.get_ref().as_array()) {
            (Some(i), Some(array)) => match array.get(i) {
                Some(element) => {
                    line = line_column(text, element.span().start).0;
                    element
                }
                None => return line,
            },
            _ => value,
        };
        match value.get_ref().as_table() {
            Some(t) => table = t,
            None => return line,
        }
    }
    line
}
