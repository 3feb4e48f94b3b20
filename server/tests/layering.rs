//! The server's module layering (`../shared/DESIGN.md`: imports point one way, http/jobs →
//! clinic → db; agents and live subscribe to clinic events), read from the source: every
//! `crate::<module>` path in code (comments and doc comments are not imports) is an edge
//! between top-level modules. The graph must have no circle, the lower layers must not name
//! the upper ones, and only the HTTP layer (and the crate root that composes it) may take the
//! whole `AppState`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        panic!("cannot read {}", dir.display())
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            sources(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The code of a line: without its `//` comment (doc comments included) and string literals.
fn code(line: &str) -> String {
    let mut out = String::new();
    let mut in_str = false;
    let mut prev = '\0';
    let chars: Vec<char> = line.chars().collect();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        if in_str {
            if c == '"' && prev != '\\' {
                in_str = false;
            }
        } else if c == '"' {
            in_str = true;
        } else if c == '/' && chars.get(i + 1) == Some(&'/') {
            break;
        } else {
            out.push(c);
        }
        prev = c;
        i += 1;
    }
    out
}

/// Top-level modules each module names: `crate::x…` and the groups of `use crate::{x, y::z}`.
fn graph() -> (BTreeMap<String, BTreeSet<String>>, Vec<String>) {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    sources(&src, &mut files);
    let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut app_state_users = Vec::new();
    for f in files {
        let rel = f.strip_prefix(&src).expect("under src");
        let first = rel
            .components()
            .next()
            .and_then(|c| c.as_os_str().to_str())
            .expect("a name");
        let module = first.trim_end_matches(".rs").to_owned();
        if module == "lib" || module == "main" {
            continue;
        }
        let text = std::fs::read_to_string(&f).expect("source");
        let mut code_text = String::new();
        for l in text.lines() {
            code_text.push_str(&code(l));
            code_text.push('\n');
        }
        let mut named = BTreeSet::new();
        let mut rest = code_text.as_str();
        while let Some(i) = rest.find("crate::") {
            rest = &rest[i + "crate::".len()..];
            if let Some(group) = rest.strip_prefix('{') {
                let end = group.find('}').unwrap_or(group.len());
                for item in group[..end].split(',') {
                    let name: String = item
                        .trim()
                        .chars()
                        .take_while(|c| c.is_alphanumeric() || *c == '_')
                        .collect();
                    named.insert(name);
                }
            } else {
                let name: String = rest
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                named.insert(name);
            }
        }
        if named.contains("AppState") {
            app_state_users.push(rel.display().to_string());
        }
        let e = edges.entry(module.clone()).or_default();
        for n in named {
            let is_module = n.chars().next().is_some_and(char::is_lowercase);
            if is_module && n != module && !n.is_empty() {
                e.insert(n);
            }
        }
    }
    (edges, app_state_users)
}

/// A circle through `start`, if there is one.
fn circle(edges: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        n: &str,
        edges: &BTreeMap<String, BTreeSet<String>>,
        path: &mut Vec<String>,
        done: &mut BTreeSet<String>,
    ) -> Option<Vec<String>> {
        if let Some(i) = path.iter().position(|p| p == n) {
            let mut c = path[i..].to_vec();
            c.push(n.to_owned());
            return Some(c);
        }
        if done.contains(n) {
            return None;
        }
        path.push(n.to_owned());
        for m in edges.get(n).into_iter().flatten() {
            if let Some(c) = visit(m, edges, path, done) {
                return Some(c);
            }
        }
        path.pop();
        done.insert(n.to_owned());
        None
    }
    let mut done = BTreeSet::new();
    for n in edges.keys() {
        if let Some(c) = visit(n, edges, &mut Vec::new(), &mut done) {
            return Some(c);
        }
    }
    None
}

#[test]
fn the_server_modules_import_one_way_without_circles() {
    let (edges, _) = graph();
    for (m, to) in &edges {
        println!(
            "{m} -> {}",
            to.iter().cloned().collect::<Vec<_>>().join(", ")
        );
    }
    assert!(
        edges.contains_key("clinic") && edges.contains_key("http"),
        "the scan found the modules: {edges:?}"
    );
    if let Some(c) = circle(&edges) {
        panic!("import circle: {}", c.join(" → "));
    }
    // The lower layers never name the upper ones.
    let forbidden: &[(&str, &[&str])] = &[
        ("db", &["http", "clinic", "agents", "live", "jobs", "auth"]),
        ("clinic", &["http", "agents", "live", "jobs", "auth"]),
        ("agents", &["http", "jobs"]),
        ("live", &["http", "agents", "jobs"]),
        ("jobs", &["http", "agents", "live"]),
        ("auth", &["http", "clinic", "agents", "live", "jobs"]),
    ];
    for (low, highs) in forbidden {
        for h in *highs {
            assert!(
                !edges.get(*low).is_some_and(|e| e.contains(*h)),
                "`{low}` imports `{h}`: {edges:?}"
            );
        }
    }
}

#[test]
fn only_the_http_layer_takes_the_whole_app_state() {
    let (_, users) = graph();
    let outside: Vec<_> = users.iter().filter(|f| !f.starts_with("http")).collect();
    assert!(
        outside.is_empty(),
        "AppState named outside http/: {outside:?}"
    );
}

#[test]
fn the_scan_sees_a_circle_when_there_is_one() {
    let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    edges.entry("a".into()).or_default().insert("b".into());
    edges.entry("b".into()).or_default().insert("c".into());
    assert_eq!(circle(&edges), None);
    edges.entry("c".into()).or_default().insert("a".into());
    assert_eq!(
        circle(&edges).map(|c| c.join(" → ")),
        Some("a → b → c → a".to_owned())
    );
    assert_eq!(code(r#"use crate::db; // crate::http"#), "use crate::db; ");
    assert_eq!(code(r#"let s = "crate::http";"#), "let s = ;");
}
