//! No crate of the workspace has an import cycle among its modules: a module uses the modules
//! below it, never one above it.
//!
//! This reads the sources; it builds nothing. For every target of every package (libraries,
//! binaries, tests, benchmarks) it follows the module tree from the target's root (`mod NAME;`,
//! `#[path]`), and collects in each file every reference into its own crate: the leaves of `use`
//! trees, and paths that start with `crate::`, `$crate::`, `super::`, `self::` or the name of a
//! child module. A reference to an item counts for the module that defines it, found through the
//! `use` declarations on the way (`pub use cell::*` in `msg/mod.rs` makes `super::CellState` a
//! reference to `msg/cell.rs`). Comments (doc links too) and string literals are not read; a
//! `mod` declaration is not a reference, a `pub use` re-export is.
//!
//! The graph is checked level by level. At a module M the nodes are M's own file and the subtree
//! of each of its children, and a reference from anywhere in one of them into another is an edge.
//! So a folder module counts as one node beside its siblings: `runtime/` using `port` while
//! `port` uses any file under `runtime/` is a cycle even if no two files use each other. A cycle
//! is reported with the references that make each of its edges.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// A token of Rust source, comments and whitespace dropped.
#[derive(Debug, Clone, PartialEq)]
enum Tok {
    /// An identifier or keyword (`$crate` included, `r#` removed).
    Ident(String),
    /// The contents of a string literal.
    Str(String),
    /// Punctuation; `::` is one token.
    Punct(String),
    /// A number, character or lifetime.
    Other,
}

#[derive(Debug, Clone)]
struct Token {
    tok: Tok,
    line: usize,
}

fn is_ident_start(c: char) -> bool {
    c.is_alphabetic() || c == '_'
}

fn is_ident_char(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// A string literal (plain, byte, C, raw) starting at `i`: its contents and the index after it.
fn string_at(c: &[char], i: usize) -> Option<(String, usize)> {
    let mut j = i;
    if matches!(c.get(j), Some('b' | 'c')) {
        j += 1;
    }
    if c.get(j) == Some(&'r') {
        j += 1;
        let mut hashes = 0;
        while c.get(j) == Some(&'#') {
            hashes += 1;
            j += 1;
        }
        if c.get(j) != Some(&'"') {
            return None;
        }
        let start = j + 1;
        let mut k = start;
        while k < c.len() {
            if c[k] == '"' && (0..hashes).all(|h| c.get(k + 1 + h) == Some(&'#')) {
                return Some((c[start..k].iter().collect(), k + 1 + hashes));
            }
            k += 1;
        }
        return Some((c[start..].iter().collect(), c.len()));
    }
    if c.get(j) != Some(&'"') {
        return None;
    }
    let mut k = j + 1;
    let mut text = String::new();
    while k < c.len() && c[k] != '"' {
        if c[k] == '\\' {
            text.push(c[k]);
            k += 1;
        }
        if k < c.len() {
            text.push(c[k]);
            k += 1;
        }
    }
    Some((text, k + 1))
}

fn lex(source: &str) -> Vec<Token> {
    let c: Vec<char> = source.chars().collect();
    let mut out = Vec::new();
    let mut line = 1;
    let mut i = 0;
    let lines_in =
        |from: usize, to: usize| c[from..to.min(c.len())].iter().filter(|&&x| x == '\n').count();
    while i < c.len() {
        let ch = c[i];
        let next = c.get(i + 1).copied();
        if ch == '\n' {
            line += 1;
            i += 1;
        } else if ch.is_whitespace() {
            i += 1;
        } else if ch == '/' && next == Some('/') {
            while i < c.len() && c[i] != '\n' {
                i += 1;
            }
        } else if ch == '/' && next == Some('*') {
            let start = i;
            let mut depth = 0;
            while i < c.len() {
                if c[i] == '/' && c.get(i + 1) == Some(&'*') {
                    depth += 1;
                    i += 2;
                } else if c[i] == '*' && c.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    i += 1;
                }
            }
            line += lines_in(start, i);
        } else if let Some((text, end)) =
            (ch == '"' || is_ident_start(ch)).then(|| string_at(&c, i)).flatten()
        {
            out.push(Token { tok: Tok::Str(text), line });
            line += lines_in(i, end);
            i = end;
        } else if ch == '\'' {
            // A character literal ('x', '\n', '\u{…}') or a lifetime or label ('a, 'outer).
            if next == Some('\\') {
                i += 3;
                while i < c.len() && c[i] != '\'' {
                    i += 1;
                }
                i += 1;
            } else if c.get(i + 2) == Some(&'\'') {
                i += 3;
            } else {
                i += 1;
                while i < c.len() && is_ident_char(c[i]) {
                    i += 1;
                }
            }
            out.push(Token { tok: Tok::Other, line });
        } else if ch == '$' {
            let end = (i + 1..c.len()).find(|&k| !is_ident_char(c[k])).unwrap_or(c.len());
            if c[i + 1..end].iter().collect::<String>() == "crate" {
                out.push(Token { tok: Tok::Ident("$crate".into()), line });
                i = end;
            } else {
                // A macro's `$name`: the `$` alone, then the name as an identifier.
                out.push(Token { tok: Tok::Punct("$".into()), line });
                i += 1;
            }
        } else if is_ident_start(ch) {
            let raw = ch == 'r' && next == Some('#');
            let start = if raw { i + 2 } else { i };
            let end = (start..c.len()).find(|&k| !is_ident_char(c[k])).unwrap_or(c.len());
            out.push(Token { tok: Tok::Ident(c[start..end].iter().collect()), line });
            i = end;
        } else if ch.is_ascii_digit() {
            while i < c.len() && is_ident_char(c[i]) {
                i += 1;
            }
            out.push(Token { tok: Tok::Other, line });
        } else if ch == ':' && next == Some(':') {
            out.push(Token { tok: Tok::Punct("::".into()), line });
            i += 2;
        } else {
            out.push(Token { tok: Tok::Punct(ch.to_string()), line });
            i += 1;
        }
    }
    out
}

/// A module path from the crate root (empty: the root).
type ModPath = Vec<String>;

/// One leaf of a `use` tree.
#[derive(Debug, Clone)]
struct Leaf {
    /// The path as written (`::` first for an explicitly external path).
    segments: Vec<String>,
    /// The name it binds; `None` for a glob.
    binding: Option<String>,
    /// A `pub` (or `pub(…)`) use: a re-export.
    public: bool,
    line: usize,
}

/// A reference from a file into the crate, as written.
#[derive(Debug, Clone)]
struct Reference {
    /// The module (file or inline) it is written in.
    module: ModPath,
    segments: Vec<String>,
    line: usize,
}

#[derive(Debug, Default)]
struct Module {
    /// The file of the module: its own for a file module, the enclosing one for an inline one.
    file: PathBuf,
    is_file: bool,
    children: BTreeSet<String>,
    /// Names of the items it defines.
    defines: BTreeSet<String>,
    /// Names in its item-level macro calls (`fixed_text!(MessageText, …)`): maybe items it
    /// defines, asked only when no module defines the name outright.
    mentions: BTreeSet<String>,
    imports: Vec<Leaf>,
}

/// One crate: its module tree and every reference of every file.
#[derive(Debug, Default)]
struct Crate {
    name: String,
    /// The workspace, for showing file names.
    workspace: PathBuf,
    modules: BTreeMap<ModPath, Module>,
    references: Vec<(ModPath, Reference)>,
}

fn ident(tokens: &[Token], i: usize) -> Option<&str> {
    match tokens.get(i).map(|t| &t.tok) {
        Some(Tok::Ident(s)) => Some(s),
        _ => None,
    }
}

fn punct(tokens: &[Token], i: usize, p: &str) -> bool {
    matches!(tokens.get(i).map(|t| &t.tok), Some(Tok::Punct(s)) if s == p)
}

/// Parses the use tree at `*i` below `prefix` into `leaves`.
fn use_tree(
    tokens: &[Token],
    i: &mut usize,
    prefix: Vec<String>,
    public: bool,
    leaves: &mut Vec<Leaf>,
) {
    let line = tokens.get(*i).map_or(0, |t| t.line);
    let mut segments = prefix;
    if punct(tokens, *i, "::") {
        segments.push("::".into());
        *i += 1;
    }
    loop {
        if let Some(name) = ident(tokens, *i) {
            segments.push(name.to_owned());
            *i += 1;
            if punct(tokens, *i, "::") {
                *i += 1;
                continue;
            }
            break;
        } else if punct(tokens, *i, "{") {
            *i += 1;
            while *i < tokens.len() && !punct(tokens, *i, "}") {
                use_tree(tokens, i, segments.clone(), public, leaves);
                if punct(tokens, *i, ",") {
                    *i += 1;
                } else if !punct(tokens, *i, "}") {
                    break;
                }
            }
            *i += 1;
            return;
        } else if punct(tokens, *i, "*") {
            *i += 1;
            leaves.push(Leaf { segments, binding: None, public, line });
            return;
        } else {
            return;
        }
    }
    if segments.last().is_some_and(|s| s == "self") {
        segments.pop();
    }
    let mut binding = segments.last().cloned();
    if ident(tokens, *i) == Some("as") {
        binding = ident(tokens, *i + 1).map(str::to_owned);
        *i += 2;
    }
    leaves.push(Leaf { segments, binding, public, line });
}

const ITEM_KEYWORDS: &[&str] =
    &["struct", "enum", "fn", "trait", "type", "union", "static", "const"];
const PATH_STARTS: &[&str] = &["crate", "$crate", "super", "self"];

/// Reads one file of module `module` into `krate`: its inline modules, definitions and `use`
/// leaves. Returns the file modules it declares (module path, file).
fn scan_structure(
    krate: &mut Crate,
    module: &ModPath,
    file: &Path,
    child_dir: &Path,
    tokens: &[Token],
) -> Vec<(ModPath, PathBuf)> {
    let mut declared = Vec::new();
    // The brace stack: `Some(name)` for an inline module's braces.
    let mut stack: Vec<Option<String>> = Vec::new();
    let mut pending_path: Option<String> = None;
    let current = |stack: &[Option<String>]| -> ModPath {
        let mut path = module.clone();
        path.extend(stack.iter().flatten().cloned());
        path
    };
    let mut i = 0;
    while i < tokens.len() {
        let here = current(&stack);
        match &tokens[i].tok {
            Tok::Punct(p) if p == "#" && punct(tokens, i + 1, "[") => {
                // An attribute: remember `#[path = "…"]` for the `mod` that follows.
                if ident(tokens, i + 2) == Some("path")
                    && punct(tokens, i + 3, "=")
                    && let Some(Token { tok: Tok::Str(s), .. }) = tokens.get(i + 4)
                {
                    pending_path = Some(s.clone());
                }
                let mut depth = 0;
                i += 1;
                while i < tokens.len() {
                    if punct(tokens, i, "[") {
                        depth += 1;
                    } else if punct(tokens, i, "]") {
                        depth -= 1;
                        if depth == 0 {
                            break;
                        }
                    }
                    i += 1;
                }
            }
            Tok::Punct(p) if p == "{" => stack.push(None),
            Tok::Punct(p) if p == "}" => {
                stack.pop();
            }
            Tok::Ident(kw) if kw == "mod" && !punct(tokens, i.wrapping_sub(1), "::") => {
                if let Some(name) = ident(tokens, i + 1) {
                    let child = [here.clone(), vec![name.to_owned()]].concat();
                    krate.modules.entry(here.clone()).or_default().children.insert(name.to_owned());
                    if punct(tokens, i + 2, ";") {
                        let inline_dir: PathBuf = stack.iter().flatten().collect();
                        let path = match pending_path.take() {
                            Some(p) => file.parent().unwrap_or(Path::new("")).join(p),
                            None => {
                                let dir = child_dir.join(inline_dir);
                                let flat = dir.join(format!("{name}.rs"));
                                if flat.exists() { flat } else { dir.join(name).join("mod.rs") }
                            }
                        };
                        declared.push((child, path));
                        i += 2;
                    } else if punct(tokens, i + 2, "{") {
                        let m = krate.modules.entry(child).or_default();
                        m.file = file.to_owned();
                        stack.push(Some(name.to_owned()));
                        i += 2;
                    }
                }
            }
            Tok::Ident(kw) if kw == "macro_rules" && punct(tokens, i + 1, "!") => {
                if let Some(name) = ident(tokens, i + 2) {
                    krate.modules.entry(here).or_default().defines.insert(name.to_owned());
                }
            }
            Tok::Ident(name)
                if name != "macro_rules"
                    && punct(tokens, i + 1, "!")
                    && ["(", "{", "["].iter().any(|p| punct(tokens, i + 2, p))
                    && stack.iter().all(Option::is_some) =>
            {
                // An item-level macro call: the names in it, to the matching bracket.
                let mut depth = 0;
                let mut mentions = BTreeSet::new();
                i += 2;
                while i < tokens.len() {
                    match &tokens[i].tok {
                        Tok::Punct(p) if ["(", "{", "["].contains(&p.as_str()) => depth += 1,
                        Tok::Punct(p) if [")", "}", "]"].contains(&p.as_str()) => {
                            depth -= 1;
                            if depth == 0 {
                                break;
                            }
                        }
                        Tok::Ident(n) => {
                            mentions.insert(n.clone());
                        }
                        _ => {}
                    }
                    i += 1;
                }
                krate.modules.entry(here).or_default().mentions.extend(mentions);
            }
            Tok::Ident(kw) if ITEM_KEYWORDS.contains(&kw.as_str()) => {
                if let Some(name) = ident(tokens, i + 1).filter(|n| !ITEM_KEYWORDS.contains(n)) {
                    krate.modules.entry(here).or_default().defines.insert(name.to_owned());
                }
            }
            Tok::Ident(kw) if kw == "use" && !punct(tokens, i + 1, "<") => {
                let public = ident(tokens, i.wrapping_sub(1)) == Some("pub")
                    || (punct(tokens, i.wrapping_sub(1), ")")
                        && (0..i)
                            .rev()
                            .find(|&k| punct(tokens, k, "("))
                            .is_some_and(|k| ident(tokens, k.wrapping_sub(1)) == Some("pub")));
                let mut leaves = Vec::new();
                i += 1;
                use_tree(tokens, &mut i, Vec::new(), public, &mut leaves);
                krate.modules.entry(here).or_default().imports.extend(leaves);
                while i < tokens.len() && !punct(tokens, i, ";") {
                    i += 1;
                }
            }
            _ => {}
        }
        i += 1;
    }
    declared
}

/// The paths in expressions, types and macros of one file (`use` declarations excepted): those
/// that start with `crate`, `$crate`, `super`, `self` or the name of a child module.
fn scan_paths(krate: &Crate, module: &ModPath, tokens: &[Token]) -> Vec<Reference> {
    let mut out = Vec::new();
    let mut stack: Vec<Option<String>> = Vec::new();
    let mut i = 0;
    while i < tokens.len() {
        let mut here = module.clone();
        here.extend(stack.iter().flatten().cloned());
        match &tokens[i].tok {
            Tok::Punct(p) if p == "{" => {
                let inline = ident(tokens, i.wrapping_sub(2)) == Some("mod");
                stack.push(if inline { ident(tokens, i - 1).map(str::to_owned) } else { None });
            }
            Tok::Punct(p) if p == "}" => {
                stack.pop();
            }
            Tok::Ident(kw) if kw == "use" && !punct(tokens, i + 1, "<") => {
                while i < tokens.len() && !punct(tokens, i, ";") {
                    i += 1;
                }
            }
            Tok::Ident(first)
                if punct(tokens, i + 1, "::")
                    && !punct(tokens, i.wrapping_sub(1), "::")
                    && (PATH_STARTS.contains(&first.as_str())
                        || krate
                            .modules
                            .get(&here)
                            .is_some_and(|m| m.children.contains(first))) =>
            {
                let line = tokens[i].line;
                let mut segments = vec![first.clone()];
                let mut j = i + 1;
                while punct(tokens, j, "::") {
                    match ident(tokens, j + 1) {
                        Some(s) => segments.push(s.to_owned()),
                        None => break,
                    }
                    j += 2;
                }
                out.push(Reference { module: here, segments, line });
                i = j - 1;
            }
            _ => {}
        }
        i += 1;
    }
    out
}

impl Crate {
    /// Reads the crate whose root file is `root`.
    fn load(name: &str, root: &Path, workspace: &Path) -> Crate {
        let mut krate =
            Crate { name: name.to_owned(), workspace: workspace.to_owned(), ..Crate::default() };
        let mut todo: Vec<(ModPath, PathBuf, bool)> = vec![(Vec::new(), root.to_owned(), true)];
        let mut tokens_of: Vec<(ModPath, Vec<Token>)> = Vec::new();
        while let Some((module, file, is_root)) = todo.pop() {
            let Ok(source) = std::fs::read_to_string(&file) else {
                continue; // a declared module without a file: the compiler says so
            };
            let tokens = lex(&source);
            let dir = file.parent().unwrap_or(Path::new("")).to_owned();
            let child_dir = if is_root || file.file_name().is_some_and(|f| f == "mod.rs") {
                dir
            } else {
                dir.join(file.file_stem().unwrap_or_default())
            };
            let m = krate.modules.entry(module.clone()).or_default();
            m.file = file.clone();
            m.is_file = true;
            let declared = scan_structure(&mut krate, &module, &file, &child_dir, &tokens);
            todo.extend(declared.into_iter().map(|(m, f)| (m, f, false)));
            tokens_of.push((module, tokens));
        }
        for (module, tokens) in &tokens_of {
            let mut references: Vec<Reference> = scan_paths(&krate, module, tokens);
            // The `use` leaves of the file's modules (its own and its inline ones).
            for (path, m) in &krate.modules {
                if path.starts_with(module)
                    && (path == module || !m.is_file)
                    && m.file == krate.modules[module].file
                {
                    references.extend(m.imports.iter().map(|leaf| Reference {
                        module: path.clone(),
                        segments: leaf.segments.clone(),
                        line: leaf.line,
                    }));
                }
            }
            krate.references.extend(references.into_iter().map(|r| (module.clone(), r)));
        }
        krate
    }

    /// Where a path written in `module` starts: the module and the segments still to walk, or
    /// `None` for a path into another crate.
    fn base<'a>(
        &self,
        module: &ModPath,
        segments: &'a [String],
    ) -> Option<(ModPath, &'a [String])> {
        let first = segments.first()?;
        match first.as_str() {
            "::" => None,
            "crate" | "$crate" => Some((Vec::new(), &segments[1..])),
            "self" => Some((module.clone(), &segments[1..])),
            "super" => {
                let mut base = module.clone();
                let mut rest = segments;
                while rest.first().is_some_and(|s| s == "super") {
                    base.pop();
                    rest = &rest[1..];
                }
                Some((base, rest))
            }
            name => {
                let m = self.modules.get(module)?;
                if m.children.contains(name) {
                    Some((module.clone(), segments))
                } else if m.defines.contains(name) {
                    Some((module.clone(), &[]))
                } else {
                    None
                }
            }
        }
    }

    /// The module a path written in `module` refers to (for an item: the module defining it);
    /// `None` for another crate's.
    fn resolve(&self, module: &ModPath, segments: &[String], depth: usize) -> Option<ModPath> {
        let (mut current, rest) = self.base(module, segments)?;
        for segment in rest {
            match segment.as_str() {
                "self" => continue,
                "super" => {
                    current.pop();
                    continue;
                }
                _ => {}
            }
            if self.modules.get(&current).is_some_and(|m| m.children.contains(segment)) {
                current.push(segment.clone());
                continue;
            }
            return self.lookup(&current, segment, depth, false).unwrap_or(Some(current));
        }
        Some(current)
    }

    /// Where the name `name` visible in `module` comes from: `None` if the module neither defines
    /// nor imports it, `Some(None)` if it comes from another crate. Through a glob import
    /// (`exported`) only the module's re-exports count, as in Rust.
    fn lookup(
        &self,
        module: &ModPath,
        name: &str,
        depth: usize,
        exported: bool,
    ) -> Option<Option<ModPath>> {
        if depth > 16 {
            return None;
        }
        let m = self.modules.get(module)?;
        if m.defines.contains(name) {
            return Some(Some(module.clone()));
        }
        if m.children.contains(name) {
            return Some(Some([module.clone(), vec![name.to_owned()]].concat()));
        }
        let visible = |l: &&Leaf| !exported || l.public;
        if let Some(leaf) =
            m.imports.iter().filter(visible).find(|l| l.binding.as_deref() == Some(name))
        {
            return Some(self.resolve(module, &leaf.segments, depth + 1));
        }
        let globs: Vec<ModPath> = m
            .imports
            .iter()
            .filter(visible)
            .filter(|l| l.binding.is_none())
            .filter_map(|l| self.resolve(module, &l.segments, depth + 1))
            .filter(|from| from != module)
            .collect();
        for from in &globs {
            if let Some(found) = self.lookup(from, name, depth + 1, true) {
                return Some(found);
            }
        }
        globs
            .into_iter()
            .find(|from| self.modules.get(from).is_some_and(|g| g.mentions.contains(name)))
            .map(Some)
    }

    /// The file module that holds `module`.
    fn file_module(&self, module: &ModPath) -> ModPath {
        let mut path = module.clone();
        while !path.is_empty() && !self.modules.get(&path).is_some_and(|m| m.is_file) {
            path.pop();
        }
        path
    }

    /// Every reference between two different files: (from, to) → where it is written.
    fn edges(&self) -> BTreeMap<(ModPath, ModPath), Vec<String>> {
        let mut edges: BTreeMap<(ModPath, ModPath), Vec<String>> = BTreeMap::new();
        for (from, reference) in &self.references {
            let Some(target) = self.resolve(&reference.module, &reference.segments, 0) else {
                continue;
            };
            let to = self.file_module(&target);
            if to != *from {
                let file = &self.modules[from].file;
                let file = file.strip_prefix(&self.workspace).unwrap_or(file);
                edges.entry((from.clone(), to)).or_default().push(format!(
                    "{}:{} {}",
                    file.display(),
                    reference.line,
                    reference.segments.join("::")
                ));
            }
        }
        edges
    }

    /// Every cycle, level by level, each in words.
    fn cycles(&self) -> Vec<String> {
        // Level (a module) → its graph: node → node → the references.
        type Graph = BTreeMap<String, BTreeMap<String, Vec<String>>>;
        let mut levels: BTreeMap<ModPath, Graph> = BTreeMap::new();
        let show = |path: &[String]| {
            if path.is_empty() { "crate".to_owned() } else { format!("crate::{}", path.join("::")) }
        };
        for ((from, to), places) in self.edges() {
            let common = from.iter().zip(&to).take_while(|(a, b)| a == b).count();
            let level = from[..common].to_vec();
            let node = |path: &ModPath| {
                if path.len() == common {
                    format!("{} (its own file)", show(path))
                } else {
                    show(&path[..=common])
                }
            };
            levels
                .entry(level)
                .or_default()
                .entry(node(&from))
                .or_default()
                .entry(node(&to))
                .or_default()
                .extend(places);
        }
        let mut found = Vec::new();
        for graph in levels.values() {
            for cycle in find_cycles(graph) {
                let mut text = format!("{}: {}", self.name, cycle.join(" → "));
                for pair in cycle.windows(2) {
                    let places = &graph[&pair[0]][&pair[1]];
                    text.push_str(&format!("\n    {} → {}:", pair[0], pair[1]));
                    for place in places.iter().take(4) {
                        text.push_str(&format!("\n      {place}"));
                    }
                    if places.len() > 4 {
                        text.push_str(&format!("\n      … {} more", places.len() - 4));
                    }
                }
                found.push(text);
            }
        }
        found
    }
}

/// The shortest cycle through each node that is on one, as its nodes with the first repeated at
/// the end; each cycle once.
fn find_cycles(graph: &BTreeMap<String, BTreeMap<String, Vec<String>>>) -> Vec<Vec<String>> {
    let nodes: BTreeSet<&String> =
        graph.keys().chain(graph.values().flat_map(|targets| targets.keys())).collect();
    let next = |n: &String| -> Vec<&String> {
        graph.get(n).map(|targets| targets.keys().collect()).unwrap_or_default()
    };
    let mut cycles: BTreeSet<Vec<String>> = BTreeSet::new();
    for &start in &nodes {
        // The shortest way back to `start` (breadth first), if there is one.
        let mut previous: BTreeMap<&String, &String> = BTreeMap::new();
        let mut queue = std::collections::VecDeque::from([start]);
        'search: while let Some(n) = queue.pop_front() {
            for m in next(n) {
                if m == start {
                    let mut path = vec![n.clone()];
                    let mut at = n;
                    while at != start {
                        at = previous[at];
                        path.push(at.clone());
                    }
                    path.reverse();
                    // One cycle, however it is entered: rotated to start at its least node.
                    let least = (0..path.len()).min_by_key(|&k| &path[k]).unwrap_or(0);
                    path.rotate_left(least);
                    path.push(path[0].clone());
                    cycles.insert(path);
                    break 'search;
                }
                if !previous.contains_key(m) {
                    previous.insert(m, n);
                    queue.push_back(m);
                }
            }
        }
    }
    cycles.into_iter().collect()
}

/// Every target root of every package of the workspace: (name for messages, root file).
fn crate_roots(workspace: &Path) -> Vec<(String, PathBuf)> {
    let read = |path: &Path| -> toml::Table {
        let text =
            std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        text.parse().unwrap_or_else(|e| panic!("{}: {e}", path.display()))
    };
    let manifest = read(&workspace.join("Cargo.toml"));
    let mut packages = vec![workspace.to_owned()];
    if let Some(members) =
        manifest.get("workspace").and_then(|w| w.get("members")).and_then(|m| m.as_array())
    {
        packages.extend(members.iter().filter_map(|m| m.as_str()).map(|m| workspace.join(m)));
    }
    let mut roots: Vec<(String, PathBuf)> = Vec::new();
    for dir in packages {
        let manifest = read(&dir.join("Cargo.toml"));
        let package = manifest
            .get("package")
            .and_then(|p| p.get("name"))
            .and_then(|n| n.as_str())
            .unwrap_or("?")
            .to_owned();
        let mut files: Vec<PathBuf> = Vec::new();
        // Targets given with a path.
        for kind in ["lib", "bin", "test", "bench", "example"] {
            let tables: Vec<&toml::Table> = match manifest.get(kind) {
                Some(toml::Value::Table(t)) => vec![t],
                Some(toml::Value::Array(a)) => a.iter().filter_map(|v| v.as_table()).collect(),
                _ => Vec::new(),
            };
            files
                .extend(tables.iter().filter_map(|t| t.get("path")?.as_str()).map(|p| dir.join(p)));
        }
        // Targets found by Cargo's conventions.
        files.extend([dir.join("src/lib.rs"), dir.join("src/main.rs")]);
        for folder in ["src/bin", "tests", "benches", "examples"] {
            let Ok(entries) = std::fs::read_dir(dir.join(folder)) else { continue };
            for entry in entries.flatten() {
                let path = entry.path();
                files.push(if path.is_dir() { path.join("main.rs") } else { path });
            }
        }
        for file in files {
            let is_rust = file.extension().is_some_and(|e| e == "rs");
            if is_rust && file.is_file() && !roots.iter().any(|(_, f)| *f == file) {
                let shown = file.strip_prefix(workspace).unwrap_or(&file).display().to_string();
                roots.push((format!("{package} ({shown})"), file));
            }
        }
    }
    roots
}

#[test]
fn no_crate_of_the_workspace_has_an_import_cycle() {
    let workspace = Path::new(env!("CARGO_MANIFEST_DIR"));
    let roots = crate_roots(workspace);
    assert!(roots.len() > 20, "too few crates found: {roots:?}");
    let mut cycles = Vec::new();
    let mut files = 0;
    for (name, root) in &roots {
        let krate = Crate::load(name, root, workspace);
        files += krate.modules.values().filter(|m| m.is_file).count();
        cycles.extend(krate.cycles());
    }
    assert!(cycles.is_empty(), "import cycles:\n{}", cycles.join("\n"));
    println!("{} crates, {files} files: no import cycle", roots.len());
}

/// The checker itself, on a made-up crate: a cycle through a re-export, a cycle between a file
/// and a folder module through a glob, and references in comments and strings that are none.
#[test]
fn the_checker_names_cycles_through_re_exports_and_folders_and_reads_no_comment() {
    let dir =
        Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("import-graph-{}", std::process::id()));
    let files: [(&str, &[&str]); 6] = [
        (
            "lib.rs",
            &[
                "//! [`crate::c::Gamma`] is a doc link",
                "mod a;",
                "mod b;",
                "mod c;",
                "mod d;",
                "pub use a::Alpha;",
                "const _: &str = \"crate::c::Gamma\";",
            ],
        ),
        ("a.rs", &["pub struct Alpha;", "pub fn f() -> crate::b::Beta { crate::b::Beta }"]),
        (
            "b.rs",
            &[
                "use crate::Alpha;",
                "pub struct Beta;",
                "/* crate::c::Gamma */",
                "#[cfg(test)]",
                "mod tests {",
                "    use super::*;",
                "}",
            ],
        ),
        (
            "c.rs",
            &["// crate::a::Alpha", "pub struct Gamma(pub super::b::Beta, pub crate::d::Delta);"],
        ),
        ("d/mod.rs", &["mod e;", "pub use e::*;"]),
        (
            "d/e.rs",
            &[
                "pub struct Delta;",
                "fn g() -> Option<crate::c::Gamma> { None }",
                "const S: &str = r#\"crate::a\"#;",
            ],
        ),
    ];
    for (name, lines) in files {
        let path = dir.join(name);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, lines.join("\n")).unwrap();
    }
    let cycles = Crate::load("made-up", &dir.join("lib.rs"), &dir).cycles();
    std::fs::remove_dir_all(&dir).unwrap();
    let firsts: Vec<&str> = cycles.iter().map(|c| c.lines().next().unwrap()).collect();
    assert_eq!(
        firsts,
        ["made-up: crate::a → crate::b → crate::a", "made-up: crate::c → crate::d → crate::c"],
        "{}",
        cycles.join("\n")
    );
    assert!(cycles[0].contains("b.rs:1 crate::Alpha"), "{}", cycles[0]);
    assert!(cycles[1].contains("d/e.rs:2 crate::c::Gamma"), "{}", cycles[1]);
}
