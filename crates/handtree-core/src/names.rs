//! Choices named on the command line and in files (presets, variants, joint layouts,
//! protocols, centre strategies): one lookup from a name to the choice, and one error that
//! lists the names known.

/// A name that is not one of a list's.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown {kind} {name:?} (known: {known})")]
pub struct UnknownName {
    /// What was being named, e.g. "joint layout".
    pub kind: &'static str,
    /// The name given.
    pub name: String,
    /// The known names, comma-separated, in the list's order.
    pub known: String,
}

/// The element of `all` whose `name` is `s` (exactly), or the error listing every name.
pub fn parse_named<T: Copy>(
    s: &str,
    all: &[T],
    name: fn(T) -> &'static str,
    kind: &'static str,
) -> Result<T, UnknownName> {
    all.iter().copied().find(|&x| name(x) == s).ok_or_else(|| UnknownName {
        kind,
        name: s.into(),
        known: all.iter().map(|&x| name(x)).collect::<Vec<_>>().join(", "),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_found_and_the_error_lists_them() {
        let all = [1u8, 2, 3];
        let name = |x: u8| ["one", "two", "three"][x as usize - 1];
        assert_eq!(parse_named("two", &all, name, "number"), Ok(2));
        let e = parse_named("Two", &all, name, "number").unwrap_err().to_string();
        assert_eq!(e, "unknown number \"Two\" (known: one, two, three)");
    }
}
