//! The WGSL preprocessor. WGSL has no includes, so the shaders are composed before naga
//! and wgpu see them:
//! - `#import name` pastes `shaders/shared/name.wgsl` (once per composed module, however
//!   many files import it; a shared module may import others);
//! - `#ifdef NAME`, `#ifndef NAME`, `#else` and `#endif` keep the lines of the defines a
//!   variant sets (`ShaderSpec::defines`), so the variants of one stage are one source;
//! - `#bindings uniform p: Params; read a: array<f32>; read_write out: array<f32>` declares
//!   the entry file's resources in order: `@group(0) @binding(0, 1, 2...)` are derived from
//!   it (the order the engine binds buffers in, `registry::reflect_bindings`), on one line;
//! - `#params a, b, scale: f32, maps: array<vec4<u32>, 4>` declares the uniform `Params`
//!   struct: a field without a type is a `u32`, and the `_padN` fields that align each
//!   vector field to 16 bytes and the struct's size to a multiple of 16 are derived (the
//!   Rust twin repeats them; `tests/shaders.rs` compares the two layouts).
//!
//! Directive lines become empty lines, so a line of an entry file keeps its number when
//! nothing above it is imported. Anything else that starts with `#` is an error.

use crate::error::{Error, Result};

/// The shared modules, by the name an `#import` gives.
pub const SHARED_MODULES: &[(&str, &str)] = &[
    ("plane", include_str!("../../shaders/shared/plane.wgsl")),
    ("patch", include_str!("../../shaders/shared/patch.wgsl")),
];

/// `source` (the entry file `file`) with its imports pasted and the `#ifdef` blocks of
/// `defines` kept.
pub fn compose(file: &str, source: &str, defines: &[&str]) -> Result<String> {
    let mut out = String::with_capacity(source.len() * 2);
    let mut imported = Vec::new();
    paste(file, source, defines, &mut imported, &mut out)?;
    Ok(out)
}

/// The declarations of a `#bindings` list (`kind name: type` items separated by `;`), on
/// one line, numbered in order.
fn bindings(file: &str, number: usize, list: &str) -> Result<String> {
    let mut out = Vec::new();
    for (index, item) in list.split(';').map(str::trim).filter(|i| !i.is_empty()).enumerate() {
        let (kind, declaration) = item.split_once(char::is_whitespace).unwrap_or((item, ""));
        let space = match kind {
            "uniform" => "uniform",
            "read" => "storage, read",
            "read_write" => "storage, read_write",
            other => {
                return Err(error(
                    file,
                    number,
                    format!("#bindings: '{other}' in '{item}' is not uniform, read or read_write"),
                ))
            }
        };
        let declaration = declaration.trim();
        if !declaration.contains(':') {
            return Err(error(file, number, format!("#bindings: '{item}' is not 'kind name: type'")));
        }
        out.push(format!("@group(0) @binding({index}) var<{space}> {declaration};"));
    }
    if out.is_empty() {
        return Err(error(file, number, "#bindings lists nothing".to_string()));
    }
    Ok(out.join(" "))
}

/// The `Params` struct of a `#params` list (`name` or `name: type` items separated by `,`),
/// on one line, with the padding the uniform layout needs made explicit.
fn params(file: &str, number: usize, list: &str) -> Result<String> {
    let mut items = Vec::new();
    let (mut depth, mut start) = (0usize, 0usize);
    for (i, c) in list.char_indices() {
        match c {
            '<' => depth += 1,
            '>' => depth = depth.saturating_sub(1),
            ',' if depth == 0 => {
                items.push(&list[start..i]);
                start = i + 1;
            }
            _ => {}
        }
    }
    items.push(&list[start..]);
    let mut fields = Vec::new();
    let (mut offset, mut pads) = (0usize, 0usize);
    let mut pad_to = |fields: &mut Vec<String>, offset: &mut usize, align: usize| {
        while !(*offset).is_multiple_of(align) {
            fields.push(format!("_pad{pads}: u32"));
            pads += 1;
            *offset += 4;
        }
    };
    for item in items.iter().map(|i| i.trim()).filter(|i| !i.is_empty()) {
        let (name, ty) = match item.split_once(':') {
            Some((n, t)) => (n.trim(), t.trim()),
            None => (item, "u32"),
        };
        let identifier = name.chars().next().is_some_and(|c| c.is_ascii_alphabetic())
            && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
        if !identifier {
            return Err(error(file, number, format!("#params: '{name}' in '{item}' is not a field name")));
        }
        let (size, align) = uniform_layout(ty).ok_or_else(|| {
            error(
                file,
                number,
                format!("#params: '{ty}' of '{name}' is not u32, i32, f32, vec2/vec4 of them or an array of vec4"),
            )
        })?;
        pad_to(&mut fields, &mut offset, align);
        fields.push(format!("{name}: {ty}"));
        offset += size;
    }
    if fields.is_empty() {
        return Err(error(file, number, "#params lists nothing".to_string()));
    }
    pad_to(&mut fields, &mut offset, 16);
    Ok(format!("struct Params {{ {} }}", fields.join(", ")))
}

/// Size and alignment of a `#params` field type in the uniform address space.
fn uniform_layout(ty: &str) -> Option<(usize, usize)> {
    let scalar = |t: &str| matches!(t.trim(), "u32" | "i32" | "f32");
    let vector =
        |t: &str, n: &str| t.strip_prefix(n).and_then(|r| r.strip_prefix('<')?.strip_suffix('>')).is_some_and(scalar);
    if scalar(ty) {
        return Some((4, 4));
    }
    if vector(ty, "vec2") {
        return Some((8, 8));
    }
    if vector(ty, "vec4") {
        return Some((16, 16));
    }
    let inner = ty.strip_prefix("array<")?.strip_suffix('>')?;
    let (element, count) = inner.rsplit_once(',')?;
    let count: usize = count.trim().trim_end_matches('u').parse().ok()?;
    (vector(element.trim(), "vec4") && count > 0).then_some((16 * count, 16))
}

fn error(file: &str, line: usize, message: String) -> Error {
    Error::Shader { shader: file.to_string(), message: format!("line {line}: {message}") }
}

/// One open `#ifdef` block: whether its lines are kept, whether the enclosing ones are,
/// and whether `#else` was seen.
struct Block {
    taken: bool,
    outer: bool,
    in_else: bool,
    line: usize,
}

/// A directive that declares something from its list: (file, line, list) to WGSL.
type Declaration = fn(&str, usize, &str) -> Result<String>;

fn paste(file: &str, source: &str, defines: &[&str], imported: &mut Vec<&'static str>, out: &mut String) -> Result<()> {
    let mut blocks: Vec<Block> = Vec::new();
    for (index, line) in source.lines().enumerate() {
        let number = index + 1;
        let keeping = blocks.last().is_none_or(|b| b.taken && b.outer);
        let Some(directive) = line.trim_start().strip_prefix('#') else {
            if keeping {
                out.push_str(line);
            }
            out.push('\n');
            continue;
        };
        let declare: Option<(&str, Declaration)> =
            [("bindings", bindings as Declaration), ("params", params)].into_iter().find_map(|(word, build)| {
                let list = directive.strip_prefix(word)?;
                (list.is_empty() || list.starts_with(char::is_whitespace)).then_some((list, build))
            });
        if let Some((list, build)) = declare {
            if keeping {
                out.push_str(&build(file, number, list)?);
            }
            out.push('\n');
            continue;
        }
        let mut words = directive.split_whitespace();
        let (word, argument, rest) = (words.next().unwrap_or(""), words.next(), words.next());
        if let Some(extra) = rest {
            return Err(error(file, number, format!("unexpected '{extra}' after #{word}")));
        }
        let name = |what: &str| argument.ok_or_else(|| error(file, number, format!("#{word} needs {what}")));
        match word {
            "ifdef" | "ifndef" => {
                let defined = defines.contains(&name("a define")?);
                blocks.push(Block {
                    taken: defined == (word == "ifdef"),
                    outer: keeping,
                    in_else: false,
                    line: number,
                });
            }
            "else" | "endif" if argument.is_some() => {
                return Err(error(file, number, format!("#{word} takes nothing")));
            }
            "else" => match blocks.last_mut() {
                Some(b) if !b.in_else => {
                    b.taken = !b.taken;
                    b.in_else = true;
                }
                Some(_) => return Err(error(file, number, "a second #else".to_string())),
                None => return Err(error(file, number, "#else without #ifdef".to_string())),
            },
            "endif" => {
                if blocks.pop().is_none() {
                    return Err(error(file, number, "#endif without #ifdef".to_string()));
                }
            }
            "import" => {
                let module = name("a module name")?;
                if keeping && !imported.contains(&module) {
                    let Some(&(shared, text)) = SHARED_MODULES.iter().find(|(n, _)| *n == module) else {
                        let known: Vec<&str> = SHARED_MODULES.iter().map(|(n, _)| *n).collect();
                        return Err(error(file, number, format!("no shared module '{module}' (known: {known:?})")));
                    };
                    // Recorded before it is pasted, so a module importing its importer stops here.
                    imported.push(shared);
                    paste(&format!("shared/{shared}.wgsl"), text, defines, imported, out)?;
                }
                out.push('\n');
                continue;
            }
            other => return Err(error(file, number, format!("unknown directive #{other}"))),
        }
        out.push('\n');
    }
    if let Some(open) = blocks.last() {
        return Err(error(file, open.line, "#ifdef without #endif".to_string()));
    }
    Ok(())
}
