//! Text helpers: positions in text files, for errors that name `file:line` (the pipeline
//! reader and the hand sidecar reader both turn the byte offsets TOML spans give into line
//! numbers), and words quoted for `sh` (the Slurm scripts, the commands a run suggests).

/// The 1-based line number of byte `offset` in `text` (offsets past the end: the last line).
pub fn line_of(text: &str, offset: usize) -> usize {
    text.as_bytes()[..offset.min(text.len())]
        .iter()
        .filter(|b| **b == b'\n')
        .count()
        + 1
}

/// `s` quoted for `sh`, always: `'a b'`, `'it'\''s'`.
pub fn sh_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// `s` as one `sh` word, quoted only when it has to be (`datasets/quick` stays as it is).
pub fn shell_word(s: &str) -> String {
    let plain = !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=:+@%,".contains(c));
    if plain { s.to_string() } else { sh_quote(s) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_of_counts_newlines() {
        assert_eq!(line_of("a\nb\nc", 0), 1);
        assert_eq!(line_of("a\nb\nc", 2), 2);
        assert_eq!(line_of("a\nb\nc", 4), 3);
    }

    #[test]
    fn shell_words_are_quoted_only_when_needed() {
        assert_eq!(shell_word("datasets/quick"), "datasets/quick");
        assert_eq!(shell_word("my data"), "'my data'");
        assert_eq!(shell_word("it's"), r"'it'\''s'");
        assert_eq!(shell_word(""), "''");
        assert_eq!(sh_quote("plain"), "'plain'");
    }
}
