//! Rater names: what a name may be, and when two names are the same person.
//!
//! A name is shown on the stats page and written into the exports, so one
//! rater must not be able to pose as another with a name that looks the
//! same. [`normalise`] takes a typed name to the form the store keeps:
//!
//! 1. Unicode NFKC (`unicode-normalization`), so compatibility forms
//!    (full-width `Ａ`, ligatures, other spaces) become their plain letters.
//! 2. Refused: control characters, invisible characters (Unicode's
//!    Default_Ignorable_Code_Point: zero-width spaces and joiners, soft
//!    hyphens, variation selectors, tags, the bidi controls such as U+202E)
//!    and whitespace other than the plain space. Runs of spaces become one;
//!    the ends are trimmed; 1 to [`MAX_NAME_CHARS`] characters remain.
//! 3. Refused: a name that mixes scripts (Unicode Technical Standard #39's
//!    single-script test, `unicode-security`): `pаul` with a Cyrillic `а`
//!    is refused, `Pavel` and `Павел` are fine; digits, spaces and
//!    punctuation belong to every script, and Han with Hiragana and Katakana
//!    counts as one (Japanese).
//!
//! Two names are the same rater when their case folds ([`fold`]: lower
//! case of the NFKC form) are equal: `carol` signs into `Carol`. A new
//! name whose [`key`] (the UTS #39 confusable skeleton of its fold: `0`
//! and `o`, `1` and `l`, `rn` and `m`, a whole-Cyrillic `аnnа` and `anna`
//! map alike) equals another rater's is refused as a look-alike. The store
//! keeps the NFKC form as typed (`Carol`) for display, and the key to
//! compare by.
//!
//! Case folding is `str::to_lowercase`, which differs from Unicode's full
//! case folding only for a handful of letters (`ß` stays `ß`, not `ss`;
//! the skeleton does not join those either).
//!
//! The default-ignorable table is written out here: `unicode-security`
//! has it, but not as public API.

use std::fmt::Write;
use unicode_normalization::UnicodeNormalization;
use unicode_script::{Script, UnicodeScript};
use unicode_security::MixedScript;

/// Longest rater name, in characters (after normalising).
pub const MAX_NAME_CHARS: usize = 40;

/// A name as the store keeps it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Name {
    /// NFKC, single spaces, trimmed: what is shown.
    pub display: String,
    /// [`key`] of the display form: what look-alikes share.
    pub key: String,
}

/// Unicode 15's Default_Ignorable_Code_Point ranges (DerivedCoreProperties.txt):
/// characters that draw as nothing. Includes every Bidi_Control character.
const INVISIBLE: &[(char, char)] = &[
    ('\u{00AD}', '\u{00AD}'),
    ('\u{034F}', '\u{034F}'),
    ('\u{061C}', '\u{061C}'),
    ('\u{115F}', '\u{1160}'),
    ('\u{17B4}', '\u{17B5}'),
    ('\u{180B}', '\u{180F}'),
    ('\u{200B}', '\u{200F}'),
    ('\u{202A}', '\u{202E}'),
    ('\u{2060}', '\u{206F}'),
    ('\u{3164}', '\u{3164}'),
    ('\u{FE00}', '\u{FE0F}'),
    ('\u{FEFF}', '\u{FEFF}'),
    ('\u{FFA0}', '\u{FFA0}'),
    ('\u{FFF0}', '\u{FFF8}'),
    ('\u{1BCA0}', '\u{1BCA3}'),
    ('\u{1D173}', '\u{1D17A}'),
    ('\u{E0000}', '\u{E0FFF}'),
];

fn invisible(c: char) -> bool {
    INVISIBLE.iter().any(|&(a, b)| (a..=b).contains(&c))
}

/// The bidi controls among [`INVISIBLE`], named apart in errors because
/// they reorder what follows them.
fn bidi_control(c: char) -> bool {
    matches!(c, '\u{061C}' | '\u{200E}' | '\u{200F}' | '\u{202A}'..='\u{202E}' | '\u{2066}'..='\u{2069}')
}

/// The name the store keeps for `typed`, or why it is refused (the
/// message names the character, by code point, or the scripts mixed).
pub fn normalise(typed: &str) -> Result<Name, String> {
    let nfkc: String = typed.nfkc().collect();
    let mut display = String::with_capacity(nfkc.len());
    for c in nfkc.chars() {
        if bidi_control(c) {
            return Err(format!(
                "a name must not contain U+{:04X}, a bidi control character (it reorders the \
                 text after it)",
                c as u32
            ));
        }
        if invisible(c) {
            return Err(format!(
                "a name must not contain U+{:04X}, an invisible character (zero-width spaces and \
                 joiners, soft hyphens, variation selectors and the like)",
                c as u32
            ));
        }
        if c.is_control() {
            return Err("a name must not contain control characters (tabs, newlines, …)".into());
        }
        if c.is_whitespace() && c != ' ' {
            return Err(format!(
                "a name must not contain U+{:04X}: the only space allowed is the plain one",
                c as u32
            ));
        }
        if c == ' ' && (display.is_empty() || display.ends_with(' ')) {
            continue;
        }
        display.push(c);
    }
    let display = display.trim_end().to_string();
    let chars = display.chars().count();
    if chars == 0 || chars > MAX_NAME_CHARS {
        return Err(format!(
            "a name must be 1 to {MAX_NAME_CHARS} characters, got {chars}"
        ));
    }
    if !display.as_str().is_single_script() {
        return Err(format!(
            "a name must be written in one script, and {display:?} mixes {}: look-alike letters \
             of another script (a Cyrillic а for a Latin a) are not allowed",
            scripts_of(&display)
        ));
    }
    let key = key(&display);
    Ok(Name { display, key })
}

/// The case fold of a name: lower case of its NFKC form (NFKC again, so
/// folding cannot leave a non-normal string).
pub fn fold(name: &str) -> String {
    let nfkc: String = name.nfkc().collect();
    nfkc.to_lowercase().nfkc().collect()
}

/// What two look-alike names share: the UTS #39 confusable skeleton of
/// the fold. Defined for any string (names stored before these rules too).
pub fn key(name: &str) -> String {
    unicode_security::skeleton(&fold(name)).collect()
}

/// `Latin and Cyrillic`: the scripts of the letters of `s`, in order of
/// first use (for the error message).
fn scripts_of(s: &str) -> String {
    let mut seen: Vec<Script> = Vec::new();
    for c in s.chars() {
        let sc = c.script();
        if !matches!(sc, Script::Common | Script::Inherited | Script::Unknown)
            && !seen.contains(&sc)
        {
            seen.push(sc);
        }
    }
    let mut out = String::new();
    for (i, sc) in seen.iter().enumerate() {
        let sep = match i {
            0 => "",
            _ if i + 1 == seen.len() => " and ",
            _ => ", ",
        };
        let _ = write!(out, "{sep}{}", sc.full_name());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn refused(typed: &str) -> String {
        normalise(typed).expect_err(typed)
    }

    #[test]
    fn nfkc_single_spaces_trimmed() {
        assert_eq!(
            normalise("  Ａda  Lovelace ").unwrap().display,
            "Ada Lovelace"
        );
        assert_eq!(normalise("ﬁona").unwrap().display, "fiona");
        // A no-break space is a space after NFKC.
        assert_eq!(normalise("a\u{00A0}b").unwrap().display, "a b");
        assert_eq!(normalise("Smith, \"Bo\"").unwrap().display, "Smith, \"Bo\"");
        assert_eq!(normalise("Павел").unwrap().display, "Павел");
        assert_eq!(normalise("山田たろう").unwrap().display, "山田たろう");
    }

    #[test]
    fn invisible_bidi_and_control_characters_are_refused() {
        assert!(refused("car\u{200B}ol").contains("U+200B, an invisible"));
        assert!(refused("car\u{200D}ol").contains("U+200D"));
        assert!(refused("\u{202E}lorac").contains("U+202E, a bidi control"));
        assert!(refused("carol\u{2066}").contains("bidi control"));
        assert!(refused("caro\u{00AD}l").contains("U+00AD"));
        assert!(refused("a\tb").contains("control"));
        assert!(refused("a\u{2028}b").contains("U+2028"));
        assert!(refused("   ").contains("1 to 40 characters, got 0"));
        assert!(refused(&"x".repeat(41)).contains("got 41"));
    }

    #[test]
    fn mixed_scripts_are_refused_naming_them() {
        let e = refused("c\u{0430}rol");
        assert!(e.contains("mixes Latin and Cyrillic"), "{e}");
        assert!(normalise("carol 2").is_ok());
    }

    #[test]
    fn case_and_look_alikes_share_a_key() {
        assert_eq!(fold("Carol"), fold("cAROL"));
        assert_eq!(key("Carol"), key("carol"));
        // A name all in Cyrillic that looks Latin.
        assert_eq!(key("\u{0430}nn\u{0430}"), key("anna"));
        assert_eq!(key("paul1"), key("paull"));
        assert_eq!(key("rnary"), key("mary"));
        assert_ne!(key("carol"), key("karol"));
    }
}
