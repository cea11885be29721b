//! The text form every spec of this module is written in: `NAME[:ITEM,ITEM,...]`, an item
//! being `key=value` or a bare value. [`StrategySpec`](super::StrategySpec) (`ucb:c=2`) and
//! [`ExplorationSpec`](super::ExplorationSpec) (`eps:start=1,end=0.05,steps=20000`,
//! `bandit:ucb,c=2`) both split their text here; which names, keys and bare values they take,
//! and what those mean, is theirs to say.

/// One item of a spec.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Item<'a> {
    /// The item as written, trimmed.
    pub(crate) text: &'a str,
    /// Key and value (each trimmed) of a `key=value` item, split at its first `=`; `None` for
    /// a bare value.
    pub(crate) pair: Option<(&'a str, &'a str)>,
}

/// Splits `text` at its first `:` into the name (trimmed) and the rest, which is empty when
/// there is no `:`.
pub(crate) fn split_name(text: &str) -> (&str, &str) {
    let (name, rest) = text.split_once(':').unwrap_or((text, ""));
    (name.trim(), rest)
}

/// The items of `rest` (what follows the name's `:`) in order: split at every `,`, trimmed,
/// empty ones skipped.
pub(crate) fn items(rest: &str) -> impl Iterator<Item = Item<'_>> {
    rest.split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|text| Item {
            text,
            pair: text.split_once('=').map(|(k, v)| (k.trim(), v.trim())),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn name_and_rest() {
        assert_eq!(split_name(" ucb : c=2 "), ("ucb", " c=2 "));
        assert_eq!(split_name(" policy "), ("policy", ""));
        assert_eq!(split_name("a:b:c"), ("a", "b:c"));
        assert_eq!(split_name(""), ("", ""));
    }

    #[test]
    fn items_are_trimmed_in_order_and_empty_ones_skipped() {
        let got: Vec<Item> = items(" 0.1 ,, k = v=w ,=3, x= ").collect();
        assert_eq!(
            got,
            vec![
                Item {
                    text: "0.1",
                    pair: None
                },
                Item {
                    text: "k = v=w",
                    pair: Some(("k", "v=w"))
                },
                Item {
                    text: "=3",
                    pair: Some(("", "3"))
                },
                Item {
                    text: "x=",
                    pair: Some(("x", ""))
                },
            ]
        );
        assert_eq!(items("").count(), 0);
        assert_eq!(items(" , ").count(), 0);
    }
}
