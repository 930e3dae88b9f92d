//! Text edits of an MJCF string, standing in for the lxml edits that
//! dm_control's Python tasks make to their models (quadruped's `make_model`):
//! a scanner over tags (comments, processing instructions, CDATA and
//! declarations skipped; quoted attribute values may hold `>`). Edits find an
//! element by tag and `name` in document order, as lxml's `find` does, and
//! return errors, never panics, on missing elements or malformed text.

use std::ops::Range;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Open,
    SelfClosing,
    Close,
}

/// One tag: its byte span in the text (from `<` to after `>`) and name.
#[derive(Debug)]
struct Tag<'a> {
    span: Range<usize>,
    name: &'a str,
    kind: Kind,
}

fn is_name_end(c: u8) -> bool {
    c.is_ascii_whitespace() || c == b'/' || c == b'>'
}

/// The end (exclusive) of `close` searched from `from`, or an error.
fn skip_past(xml: &str, from: usize, close: &str, what: &str) -> Result<usize, String> {
    xml[from..]
        .find(close)
        .map(|i| from + i + close.len())
        .ok_or_else(|| format!("unterminated {what} at byte {from}"))
}

/// The next element tag at or after byte `from`.
fn next_tag(xml: &str, mut from: usize) -> Result<Option<Tag<'_>>, String> {
    let b = xml.as_bytes();
    loop {
        let Some(i) = xml[from..].find('<') else {
            return Ok(None);
        };
        let start = from + i;
        let rest = &xml[start..];
        if rest.starts_with("<!--") {
            from = skip_past(xml, start + 4, "-->", "comment")?;
            continue;
        }
        if rest.starts_with("<![CDATA[") {
            from = skip_past(xml, start, "]]>", "CDATA section")?;
            continue;
        }
        if rest.starts_with("<?") {
            from = skip_past(xml, start, "?>", "processing instruction")?;
            continue;
        }
        if rest.starts_with("<!") {
            from = skip_past(xml, start, ">", "declaration")?;
            continue;
        }
        let closing = rest.starts_with("</");
        let name_start = start + if closing { 2 } else { 1 };
        let mut j = name_start;
        while j < b.len() && !is_name_end(b[j]) {
            j += 1;
        }
        let name = &xml[name_start..j];
        if name.is_empty() {
            return Err(format!("tag without a name at byte {start}"));
        }
        // Find the closing '>' outside quoted attribute values.
        let mut quote = None;
        while j < b.len() {
            match (quote, b[j]) {
                (None, b'"' | b'\'') => quote = Some(b[j]),
                (Some(q), c) if c == q => quote = None,
                (None, b'>') => break,
                _ => {}
            }
            j += 1;
        }
        if j >= b.len() {
            return Err(format!("unterminated tag <{name} at byte {start}"));
        }
        let kind = if closing {
            Kind::Close
        } else if b[j - 1] == b'/' {
            Kind::SelfClosing
        } else {
            Kind::Open
        };
        return Ok(Some(Tag {
            span: start..j + 1,
            name,
            kind,
        }));
    }
}

/// The attributes of a start tag, as (name, byte range of the value in `xml`).
fn attributes<'a>(xml: &'a str, tag: &Tag<'a>) -> Result<Vec<(&'a str, Range<usize>)>, String> {
    let b = xml.as_bytes();
    let end = tag.span.end - 1; // the '>'
    let mut i = tag.span.start + 1 + tag.name.len();
    let mut out = Vec::new();
    loop {
        while i < end && b[i].is_ascii_whitespace() {
            i += 1;
        }
        if i >= end || b[i] == b'/' {
            return Ok(out);
        }
        let name_start = i;
        while i < end && b[i] != b'=' && !b[i].is_ascii_whitespace() {
            i += 1;
        }
        let name = &xml[name_start..i];
        while i < end && b[i].is_ascii_whitespace() {
            i += 1;
        }
        let bad = || {
            format!(
                "malformed attribute {name:?} in <{}> at byte {}",
                tag.name, tag.span.start
            )
        };
        if i >= end || b[i] != b'=' {
            return Err(bad());
        }
        i += 1;
        while i < end && b[i].is_ascii_whitespace() {
            i += 1;
        }
        if i >= end || (b[i] != b'"' && b[i] != b'\'') {
            return Err(bad());
        }
        let q = b[i];
        let value_start = i + 1;
        let value_end = xml[value_start..end]
            .find(q as char)
            .map(|k| value_start + k)
            .ok_or_else(bad)?;
        out.push((name, value_start..value_end));
        i = value_end + 1;
    }
}

/// The first element (document order) with this tag and, if given, this
/// `name` attribute: its start tag and the byte span of the whole element.
fn find<'a>(
    xml: &'a str,
    tag: &str,
    name: Option<&str>,
) -> Result<Option<(Tag<'a>, Range<usize>)>, String> {
    let mut from = 0;
    while let Some(t) = next_tag(xml, from)? {
        from = t.span.end;
        if t.kind == Kind::Close || t.name != tag {
            continue;
        }
        if let Some(want) = name {
            let attrs = attributes(xml, &t)?;
            if !attrs
                .iter()
                .any(|(n, v)| *n == "name" && &xml[v.clone()] == want)
            {
                continue;
            }
        }
        if t.kind == Kind::SelfClosing {
            let span = t.span.clone();
            return Ok(Some((t, span)));
        }
        // Find the matching end tag.
        let mut depth = 1usize;
        let mut at = t.span.end;
        loop {
            let Some(u) = next_tag(xml, at)? else {
                return Err(format!("<{tag}> at byte {} is never closed", t.span.start));
            };
            at = u.span.end;
            match u.kind {
                Kind::Open => depth += 1,
                Kind::SelfClosing => {}
                Kind::Close => {
                    depth -= 1;
                    if depth == 0 {
                        if u.name != tag {
                            return Err(format!(
                                "<{tag}> at byte {} is closed by </{}>",
                                t.span.start, u.name
                            ));
                        }
                        let span = t.span.start..u.span.end;
                        return Ok(Some((t, span)));
                    }
                }
            }
        }
    }
    Ok(None)
}

fn not_found(tag: &str, name: &str) -> String {
    format!("element with tag {tag:?} and name {name:?} not found")
}

/// Widens `span` to its whole line when only whitespace surrounds it there.
fn whole_line(xml: &str, span: Range<usize>) -> Range<usize> {
    let before = &xml[..span.start];
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let after = &xml[span.end..];
    let line_end = after.find('\n').map_or(xml.len(), |i| span.end + i + 1);
    let blank = |s: &str| s.trim().is_empty();
    if blank(&xml[line_start..span.start]) && blank(&xml[span.end..line_end]) {
        line_start..line_end
    } else {
        span
    }
}

fn cut(xml: &str, span: Range<usize>) -> String {
    let span = whole_line(xml, span);
    let mut out = String::with_capacity(xml.len() - span.len());
    out.push_str(&xml[..span.start]);
    out.push_str(&xml[span.end..]);
    out
}

/// Removes the first `<tag name="name">` element with all its children
/// (`xml_tools.find_element` + `remove`); an error if there is none.
pub fn remove_element(xml: &str, tag: &str, name: &str) -> Result<String, String> {
    let (_, span) = find(xml, tag, Some(name))?.ok_or_else(|| not_found(tag, name))?;
    Ok(cut(xml, span))
}

/// Removes every `<tag>` element (`findall('.//tag')` + `remove`); returns
/// the text and how many were removed.
pub fn remove_all(xml: &str, tag: &str) -> Result<(String, usize), String> {
    let mut xml = xml.to_string();
    let mut n = 0;
    while let Some((_, span)) = find(&xml, tag, None)? {
        xml = cut(&xml, span);
        n += 1;
    }
    Ok((xml, n))
}

fn escape(value: &str) -> String {
    value
        .replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('"', "&quot;")
}

/// Sets attribute `attr` of the first `<tag name="name">` to `value`, adding
/// it if absent; an error if there is no such element.
pub fn set_attribute(
    xml: &str,
    tag: &str,
    name: &str,
    attr: &str,
    value: &str,
) -> Result<String, String> {
    let (t, _) = find(xml, tag, Some(name))?.ok_or_else(|| not_found(tag, name))?;
    let value = escape(value);
    let attrs = attributes(xml, &t)?;
    let (range, text) = match attrs.iter().find(|(n, _)| *n == attr) {
        Some((_, v)) => (v.clone(), value),
        None => {
            let end = t.span.end - if t.kind == Kind::SelfClosing { 2 } else { 1 };
            (end..end, format!(" {attr}=\"{value}\""))
        }
    };
    let mut out = String::with_capacity(xml.len() + text.len());
    out.push_str(&xml[..range.start]);
    out.push_str(&text);
    out.push_str(&xml[range.end..]);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::{remove_all, remove_element, set_attribute};

    const SNIPPET: &str = r#"<mujoco model="m">
  <!-- <geom name="floor" size="1 1 1"/> in a comment -->
  <worldbody>
    <geom name="floor" type="plane" size="15 15 .5" material="grid"/>
    <geom name="wall" pos="0 0 1"/> <site name="target" size=".4"/>
    <body name="torso" pos="0 0 .57">
      <body name="torso_child"><geom name="ball" note="a > b"/></body>
    </body>
    <body name="ball" pos="0 0 3">
      <freejoint name="ball_root"/>
      <body name="inner"><geom name="ball"/></body>
      <geom name="ball2" size=".15"></geom>
    </body>
    <geom name='quoted' size="1"></geom>
  </worldbody>
  <sensor>
    <accelerometer name="imu_accel" site="torso"/>
    <rangefinder name="rf_00" site="rf_00"/>
    <rangefinder name="rf_01" site="rf_01"></rangefinder>
  </sensor>
</mujoco>
"#;

    #[test]
    fn removes_a_body_with_its_children() {
        let out = remove_element(SNIPPET, "body", "ball").unwrap();
        assert!(!out.contains("ball_root"));
        assert!(!out.contains("inner"));
        assert!(!out.contains("ball2"));
        assert!(!out.contains("pos=\"0 0 3\""));
        // The whole line goes; the rest is untouched.
        let expected = SNIPPET.replace(
            "    <body name=\"ball\" pos=\"0 0 3\">\n      <freejoint name=\"ball_root\"/>\n      <body name=\"inner\"><geom name=\"ball\"/></body>\n      <geom name=\"ball2\" size=\".15\"></geom>\n    </body>\n",
            "",
        );
        assert_eq!(out, expected);
        // A geom named "ball" inside the torso is found first for tag geom.
        let out = remove_element(SNIPPET, "geom", "ball").unwrap();
        assert!(out.contains("<body name=\"torso_child\"></body>"));
        assert!(out.contains("<body name=\"inner\"><geom name=\"ball\"/></body>"));
    }

    #[test]
    fn removes_self_closing_and_paired_elements() {
        // Two elements on one line: only the element's own text goes.
        let out = remove_element(SNIPPET, "geom", "wall").unwrap();
        assert!(out.contains("\n     <site name=\"target\" size=\".4\"/>\n"));
        let out = remove_element(&out, "site", "target").unwrap();
        assert!(!out.contains("wall") && !out.contains("target"));
        let out = remove_element(SNIPPET, "geom", "quoted").unwrap();
        assert!(!out.contains("quoted"));
        assert_eq!(
            out.len(),
            SNIPPET.len() - "    <geom name='quoted' size=\"1\"></geom>\n".len()
        );
    }

    #[test]
    fn missing_elements_are_errors() {
        let err = remove_element(SNIPPET, "geom", "nope").unwrap_err();
        assert!(
            err.contains("\"geom\"") && err.contains("\"nope\""),
            "{err}"
        );
        // The tag must match too: there is a body "torso" but no geom "torso".
        assert!(remove_element(SNIPPET, "geom", "torso").is_err());
        assert!(set_attribute(SNIPPET, "geom", "nope", "size", "1").is_err());
        // Malformed text gives errors, not panics.
        assert!(remove_element("<a><geom name=\"x\">", "geom", "x").is_err());
        assert!(remove_element("<a><geom name=\"x\"", "geom", "x").is_err());
        assert!(remove_element("<a><geom name=\"x\"></body></a>", "geom", "x").is_err());
    }

    #[test]
    fn removes_all_of_a_tag() {
        let (out, n) = remove_all(SNIPPET, "rangefinder").unwrap();
        assert_eq!(n, 2);
        assert!(!out.contains("rangefinder") && !out.contains("rf_0"));
        assert!(out.contains("<accelerometer name=\"imu_accel\" site=\"torso\"/>\n  </sensor>"));
        let (same, n) = remove_all(&out, "rangefinder").unwrap();
        assert_eq!((same.as_str(), n), (out.as_str(), 0));
    }

    #[test]
    fn sets_an_attribute() {
        let out = set_attribute(SNIPPET, "geom", "floor", "size", "10.0 10.0 .5").unwrap();
        assert!(out.contains(
            "<geom name=\"floor\" type=\"plane\" size=\"10.0 10.0 .5\" material=\"grid\"/>"
        ));
        // The commented-out floor is not touched.
        assert!(out.contains("<!-- <geom name=\"floor\" size=\"1 1 1\"/> in a comment -->"));
        let out = set_attribute(SNIPPET, "geom", "wall", "size", "1 2").unwrap();
        assert!(out.contains("<geom name=\"wall\" pos=\"0 0 1\" size=\"1 2\"/>"));
        let out = set_attribute(SNIPPET, "geom", "quoted", "rgba", "1 0 0 1").unwrap();
        assert!(out.contains("<geom name='quoted' size=\"1\" rgba=\"1 0 0 1\"></geom>"));
    }
}
