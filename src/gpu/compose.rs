//! The WGSL preprocessor. WGSL has no includes, so the shaders are composed before naga
//! and wgpu see them:
//! - `#import name` pastes `shaders/shared/name.wgsl` (once per composed module, however
//!   many files import it; a shared module may import others);
//! - `#ifdef NAME`, `#ifndef NAME`, `#else` and `#endif` keep the lines of the defines a
//!   variant sets (`ShaderSpec::defines`), so the variants of one stage are one source;
//! - `#bindings uniform p: Params; read a: array<f32>; read_write out: array<f32>` declares
//!   the entry file's resources in order: `@group(0) @binding(0, 1, 2...)` are derived from
//!   it (the order the engine binds buffers in, `registry::reflect_bindings`), on one line.
//!
//! Directive lines become empty lines, so a line of an entry file keeps its number when
//! nothing above it is imported. Anything else that starts with `#` is an error.

use crate::error::{Error, Result};

/// The shared modules, by the name an `#import` gives.
pub const SHARED_MODULES: &[(&str, &str)] = &[("plane", include_str!("../../shaders/shared/plane.wgsl"))];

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
        if let Some(list) = directive.strip_prefix("bindings") {
            if keeping {
                out.push_str(&bindings(file, number, list)?);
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
