//! The user documentation cannot rot: the CLI reference is the command line's own help, every
//! `nbv ...` command quoted in README.md and docs/*.md parses, every relative link and image
//! exists, the architecture page's crate list and schedule match the code, and the planner that
//! docs/planners.md tells how to write is the one `tests/suite/own_planner.rs` runs.
//!
//! `NBV_UPDATE_DOCS=1 cargo test --release --test suite docs::` rewrites the generated parts (docs/cli.md
//! and the architecture page's generated blocks) instead of failing on them.

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn updating() -> bool {
    std::env::var_os("NBV_UPDATE_DOCS").is_some_and(|v| v == "1")
}

/// README.md and the user pages (docs/*.md; the dated notebook under docs/notes quotes the
/// commands of its day, which may since have changed).
fn user_pages() -> Vec<PathBuf> {
    let mut pages = vec![root().join("README.md")];
    pages.extend(markdown_in(&root().join("docs")));
    pages
}

/// The Markdown files directly in `dir`, in name order.
fn markdown_in(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    files.sort();
    files
}

/// Every Markdown file of the repository's documentation, notebook included.
fn all_pages() -> Vec<PathBuf> {
    let mut pages = user_pages();
    pages.extend(markdown_in(&root().join("docs/notes")));
    pages.push(root().join("python/README.md"));
    pages
}

fn check_generated(path: &Path, generated: &str) {
    let current = std::fs::read_to_string(path).unwrap_or_default();
    if current == generated {
        return;
    }
    if updating() {
        std::fs::write(path, generated).unwrap();
        return;
    }
    panic!("{} is out of date: run NBV_UPDATE_DOCS=1 cargo test --release --test suite docs::", path.display());
}

#[test]
fn the_planner_the_docs_tell_how_to_write_is_the_one_a_test_runs() {
    let page = std::fs::read_to_string(root().join("docs/planners.md")).unwrap();
    let section = &page[page.find("## Write your own planner").expect("the section")..];
    let code = section.split("```rust\n").nth(1).and_then(|c| c.split("```\n").next()).expect("its first Rust block");
    let test = std::fs::read_to_string(root().join("tests/suite/own_planner.rs")).unwrap();
    let begin = "// docs/planners.md, \"Write your own planner\": begin\n";
    let ran = test.split(begin).nth(1).and_then(|t| t.split("// docs/planners.md").next()).expect("the marked block");
    assert_eq!(ran, code, "docs/planners.md's planner and tests/suite/own_planner.rs's differ");
}

#[test]
fn the_cli_reference_is_the_command_lines_own_help() {
    check_generated(&root().join("docs/cli.md"), &nbv_app::cli::reference_markdown());
}

/// Splits a shell command line into words (single and double quotes, backslash escapes).
fn shell_words(line: &str) -> Vec<String> {
    let (mut words, mut word, mut in_word) = (Vec::new(), String::new(), false);
    let mut chars = line.chars();
    let mut quote: Option<char> = None;
    while let Some(c) = chars.next() {
        match (quote, c) {
            (Some(q), c) if c == q => quote = None,
            (Some(_), c) => word.push(c),
            (None, '\'' | '"') => {
                quote = Some(c);
                in_word = true;
            }
            (None, '\\') => {
                if let Some(n) = chars.next() {
                    word.push(n);
                    in_word = true;
                }
            }
            (None, c) if c.is_whitespace() => {
                if in_word {
                    words.push(std::mem::take(&mut word));
                    in_word = false;
                }
            }
            (None, c) => {
                word.push(c);
                in_word = true;
            }
        }
    }
    if in_word {
        words.push(word);
    }
    words
}

/// The `nbv ...` command lines a page quotes: lines of its code blocks, and inline code spans.
fn quoted_commands(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut in_block = false;
    let mut shell_block = false;
    for line in text.lines() {
        let trimmed = line.trim_start();
        if trimmed.starts_with("```") {
            in_block = !in_block;
            shell_block =
                in_block && matches!(trimmed.trim_start_matches('`'), "" | "sh" | "bash" | "shell" | "console");
            continue;
        }
        if in_block {
            if shell_block && trimmed.starts_with("nbv ") {
                // A comment ends the command; continuation lines are not used in the docs.
                let command = trimmed.split(" #").next().unwrap_or(trimmed);
                out.push(command.trim().to_string());
            }
            continue;
        }
        // Inline spans: `nbv ...`, possibly broken across a line (the span then ends there).
        let mut rest = line;
        while let Some(start) = rest.find('`') {
            let after = &rest[start + 1..];
            let Some(end) = after.find('`') else { break };
            let span = &after[..end];
            if span.starts_with("nbv ") {
                out.push(span.to_string());
            }
            rest = &after[end + 1..];
        }
    }
    out
}

/// Placeholders the docs use for values, and a value of the right kind for each.
fn with_placeholders(word: &str) -> String {
    match word {
        "N" => "1".into(),
        "K/N" => "1/2".into(),
        "M" => "0.03".into(),
        "S" | "SEED" => "0".into(),
        "LOW,HIGH" => "0.5,1.5".into(),
        "JSON" => "{}".into(),
        other => other.replace("…", "x").replace("...", "x"),
    }
}

#[test]
fn every_quoted_nbv_command_parses() {
    let mut failures = Vec::new();
    let mut checked = 0;
    for page in user_pages() {
        let text = std::fs::read_to_string(&page).unwrap();
        for command in quoted_commands(&text) {
            let words: Vec<String> = shell_words(&command).iter().map(|w| with_placeholders(w)).collect();
            // A span that quotes only part of a command line (`nbv run --plant`, a flag's name
            // alone) still has to name real subcommands and flags.
            if let Err(e) = nbv_app::cli::check_args(&words) {
                use clap::error::ErrorKind;
                let partial = matches!(
                    e.kind(),
                    ErrorKind::MissingRequiredArgument
                        | ErrorKind::InvalidValue
                        | ErrorKind::DisplayHelp
                        | ErrorKind::DisplayVersion
                ) && words.iter().any(|w| w.chars().all(|c| c.is_ascii_uppercase() || c == '_'));
                // A span that ends at a flag's name (`nbv run --config`) names a real flag.
                let ends_at_flag = e.kind() == ErrorKind::InvalidValue && e.to_string().contains("none was supplied");
                if !partial
                    && !ends_at_flag
                    && !matches!(
                        e.kind(),
                        ErrorKind::DisplayHelp
                            | ErrorKind::DisplayVersion
                            | ErrorKind::MissingRequiredArgument
                            | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
                    )
                {
                    let first = e.to_string().lines().next().unwrap_or("").to_string();
                    failures.push(format!("{}: `{command}`: {first}", page.display()));
                }
            }
            checked += 1;
        }
    }
    assert!(checked > 40, "only {checked} commands found: the extraction is broken");
    assert!(failures.is_empty(), "{} quoted commands do not parse:\n{}", failures.len(), failures.join("\n"));
}

/// Every text in `text` that follows `open` and runs up to the next `close`.
fn between(text: &str, open: &str, close: char) -> Vec<String> {
    let mut found = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find(open) {
        let after = &rest[i + open.len()..];
        if let Some(end) = after.find(close) {
            found.push(after[..end].to_string());
        }
        rest = after;
    }
    found
}

#[test]
fn every_relative_link_and_image_exists() {
    let mut missing = Vec::new();
    let mut checked = 0;
    for page in all_pages() {
        let text = std::fs::read_to_string(&page).unwrap();
        let dir = page.parent().unwrap();
        // Markdown links and images, `](target)`, and HTML images, `src="target"`.
        let mut targets = between(&text, "](", ')');
        targets.extend(between(&text, "src=\"", '"'));
        for target in targets {
            let target = target.split_whitespace().next().unwrap_or("");
            if target.is_empty() || target.starts_with('#') || target.contains("://") || target.starts_with("mailto:") {
                continue;
            }
            let file = target.split('#').next().unwrap();
            checked += 1;
            if !dir.join(file).exists() {
                missing.push(format!("{}: {target}", page.display()));
            }
        }
    }
    assert!(checked > 20, "only {checked} links found: the extraction is broken");
    assert!(missing.is_empty(), "links to nothing:\n{}", missing.join("\n"));
}

/// The workspace's crates (the app first, then `plugins/*` by name): name, description and
/// every dependency's name, read from the manifests.
fn crates() -> Vec<(String, String, Vec<String>)> {
    let manifest = std::fs::read_to_string(root().join("Cargo.toml")).unwrap();
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root().join("plugins"))
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("Cargo.toml").exists())
        .collect();
    dirs.sort();
    dirs.insert(0, root());
    let read = |dir: &Path| {
        let text = std::fs::read_to_string(dir.join("Cargo.toml")).unwrap();
        let field = |key: &str| {
            text.lines()
                .find_map(|l| l.strip_prefix(&format!("{key} = \"")).map(|v| v.trim_end_matches('"').to_string()))
                .unwrap_or_default()
        };
        let deps_section = text.split("[dependencies]").nth(1).unwrap_or("").split("\n[").next().unwrap_or("");
        let deps: Vec<String> = deps_section
            .lines()
            .filter_map(|l| l.split(['.', ' ', '=']).next().map(str::to_string))
            .filter(|d| !d.is_empty())
            .collect();
        (field("name"), field("description"), deps)
    };
    assert!(manifest.contains("members = [\"plugins/*\"]"), "the workspace's members are plugins/*");
    dirs.iter().map(|d| read(d)).collect()
}

/// The crates' table: each with its description and the workspace crates it depends on.
fn crate_table() -> String {
    let crates = crates();
    let names: Vec<String> = crates.iter().map(|c| c.0.clone()).collect();
    let mut md = String::from("| crate | what it is | depends on (this workspace) |\n|---|---|---|\n");
    for (name, description, deps) in &crates {
        let ours: Vec<String> = deps.iter().filter(|d| names.contains(d)).map(|d| format!("`{d}`")).collect();
        let dir = if name == "nbv" { ".".to_string() } else { format!("plugins/{name}") };
        md.push_str(&format!(
            "| `{name}` (`{dir}`) | {description} | {} |\n",
            if ours.is_empty() { "–".into() } else { ours.join(", ") }
        ));
    }
    md
}

/// The crates' dependency graph as a Mermaid flowchart (GitHub draws it): the app's crates (the
/// app and those over it), the Bevy plugins and the pure crates, without Bevy, apart, and an
/// arrow from each crate to each workspace crate it depends on.
fn crate_graph() -> String {
    let crates = crates();
    let names: Vec<String> = crates.iter().map(|c| c.0.clone()).collect();
    let group = |members: Vec<&String>| members.iter().map(|n| format!("    {n}\n")).collect::<String>();
    let uses_bevy = |deps: &[String]| deps.iter().any(|d| d == "bevy" || d == "bevy_rapier3d");
    // The app, its library and what is built on them (the Python extension).
    let is_app = |name: &str| name == "nbv" || name == "nbv_lab";
    let app = |c: &(String, String, Vec<String>)| is_app(&c.0) || c.2.iter().any(|d| is_app(d));
    let apps: Vec<&String> = crates.iter().filter(|c| app(c)).map(|c| &c.0).collect();
    let pure: Vec<&String> = crates.iter().filter(|c| !app(c) && !uses_bevy(&c.2)).map(|c| &c.0).collect();
    let plugins: Vec<&String> = crates.iter().filter(|c| !app(c) && uses_bevy(&c.2)).map(|c| &c.0).collect();
    let mut md = String::from("```mermaid\nflowchart LR\n");
    md.push_str(&format!("  subgraph app [\"the app\"]\n{}  end\n", group(apps)));
    md.push_str(&format!("  subgraph bevy [\"Bevy plugins\"]\n{}  end\n", group(plugins)));
    md.push_str(&format!("  subgraph pure [\"pure crates, no Bevy\"]\n{}  end\n", group(pure)));
    for (name, _, deps) in &crates {
        for d in deps.iter().filter(|d| names.contains(d)) {
            md.push_str(&format!("  {name} --> {d}\n"));
        }
    }
    md.push_str("```\n");
    md
}

/// The per-tick system sets of `nbv_sim::NbvSet`, in order, with their one-line docs.
/// The plugins that put systems in each set, read from the sources of every crate: `set name`
/// to `crate::Plugin` names, in crate order. A system is the plugin's whose `impl Plugin for`
/// block (the last one above it in its file) adds it with `in_set(NbvSet::…)`.
fn plugins_by_set() -> std::collections::BTreeMap<String, Vec<String>> {
    fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else { return };
        let mut paths: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
        paths.sort();
        for path in paths {
            if path.is_dir() {
                rust_files(&path, out);
            } else if path.extension().is_some_and(|e| e == "rs") {
                out.push(path);
            }
        }
    }
    let mut crates: Vec<(String, PathBuf)> = vec![("nbv".into(), root().join("src"))];
    for entry in std::fs::read_dir(root().join("plugins")).unwrap().filter_map(|e| e.ok()) {
        crates.push((entry.file_name().to_string_lossy().into_owned(), entry.path().join("src")));
    }
    crates.sort();
    let mut sets: std::collections::BTreeMap<String, Vec<String>> = Default::default();
    for (name, src) in crates {
        let mut files = Vec::new();
        rust_files(&src, &mut files);
        for file in files {
            let text = std::fs::read_to_string(&file).unwrap();
            let mut plugin: Option<String> = None;
            for line in text.lines() {
                if let Some(rest) = line.trim_start().strip_prefix("impl Plugin for ") {
                    let p = rest.split(|c: char| !c.is_alphanumeric() && c != '_').next().unwrap_or_default();
                    plugin = Some(format!("{name}::{p}"));
                } else if line.starts_with("impl") || line.starts_with("fn ") || line.starts_with("pub fn ") {
                    plugin = None;
                }
                let Some(plugin) = &plugin else { continue };
                for part in line.split("in_set(NbvSet::").skip(1) {
                    let set: String = part.chars().take_while(|c| c.is_alphanumeric()).collect();
                    let list = sets.entry(set).or_default();
                    if !list.contains(plugin) {
                        list.push(plugin.clone());
                    }
                }
            }
        }
    }
    sets
}

fn schedule_table() -> String {
    let text = std::fs::read_to_string(root().join("plugins/nbv_sim/src/lib.rs")).unwrap();
    let body = text.split("pub enum NbvSet {").nth(1).unwrap().split("\n}").next().unwrap();
    let plugins = plugins_by_set();
    let mut md = String::from("| order | set | what runs there | plugins with systems there |\n|---:|---|---|---|\n");
    let mut doc = Vec::new();
    let mut k = 0;
    for line in body.lines().map(str::trim) {
        if let Some(d) = line.strip_prefix("///") {
            doc.push(d.trim().to_string());
        } else if let Some(variant) = line.strip_suffix(',') {
            k += 1;
            let names: Vec<String> =
                plugins.get(variant).map(|v| v.iter().map(|n| format!("`{n}`")).collect()).unwrap_or_default();
            md.push_str(&format!("| {k} | `NbvSet::{variant}` | {} | {} |\n", doc.join(" "), names.join(", ")));
            doc.clear();
        }
    }
    md
}

fn replace_generated(text: &str, name: &str, block: &str) -> String {
    let begin = format!("<!-- generated: {name} begin -->\n");
    let end = format!("<!-- generated: {name} end -->");
    let b = text.find(&begin).unwrap_or_else(|| panic!("docs/architecture.md has no `{begin}`")) + begin.len();
    let e = text[b..].find(&end).unwrap_or_else(|| panic!("docs/architecture.md has no `{end}`")) + b;
    format!("{}{block}{}", &text[..b], &text[e..])
}

#[test]
fn the_architecture_page_lists_the_crates_and_the_schedule_as_they_are() {
    let path = root().join("docs/architecture.md");
    let text = std::fs::read_to_string(&path).unwrap();
    let text = replace_generated(&text, "crates", &crate_table());
    let text = replace_generated(&text, "crate-graph", &crate_graph());
    let text = replace_generated(&text, "schedule", &schedule_table());
    check_generated(&path, &text);
}

/// A crate's top-level modules (`<src>/<module>.rs` or `<src>/<module>/`) and, for each, the
/// other modules its code names through `crate::` (comments left out).
fn module_imports(src: &Path) -> std::collections::BTreeMap<String, std::collections::BTreeSet<String>> {
    fn visit(
        dir: &Path,
        module: &str,
        out: &mut std::collections::BTreeMap<String, std::collections::BTreeSet<String>>,
    ) {
        for entry in std::fs::read_dir(dir).unwrap().filter_map(|e| e.ok()) {
            let path = entry.path();
            let name = path.file_stem().unwrap().to_string_lossy().into_owned();
            let module = if module.is_empty() { name.clone() } else { module.to_string() };
            if path.is_dir() {
                visit(&path, &module, out);
                continue;
            }
            if module == "lib" || module == "main" {
                continue;
            }
            let text = std::fs::read_to_string(&path).unwrap();
            let uses = out.entry(module.clone()).or_default();
            for line in text.lines().filter(|l| !l.trim_start().starts_with("//")) {
                for part in line.split("crate::").skip(1) {
                    let used: String = part.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
                    if !used.is_empty() && used != module && used.chars().next().is_some_and(char::is_lowercase) {
                        uses.insert(used);
                    }
                }
            }
        }
    }
    let mut out = Default::default();
    visit(src, "", &mut out);
    out
}

/// The command line is the app's leaf and the modules of the app and of its library form
/// layers: no module imports `cli`, and the imports between modules have no circle.
#[test]
fn the_apps_modules_have_no_import_circle_and_nothing_imports_the_cli() {
    let app = module_imports(&root().join("src"));
    let lab = module_imports(&root().join("plugins/nbv_lab/src"));
    assert!(["cli", "options", "report", "tools"].iter().all(|m| app.contains_key(*m)), "{app:?}");
    assert!(["trial", "experiments", "planners", "files"].iter().all(|m| lab.contains_key(*m)), "{lab:?}");
    for (module, uses) in &app {
        assert!(!uses.contains("cli"), "{module} imports cli: what it needs belongs in options or files");
    }
    for imports in [app, lab] {
        check_no_circle(&imports);
    }
}

/// Panics with the circle when the module imports `imports` have one.
fn check_no_circle(imports: &std::collections::BTreeMap<String, std::collections::BTreeSet<String>>) {
    // Depth-first search for a back edge.
    fn circle(
        m: &str,
        imports: &std::collections::BTreeMap<String, std::collections::BTreeSet<String>>,
        path: &mut Vec<String>,
        done: &mut std::collections::BTreeSet<String>,
    ) -> Option<Vec<String>> {
        if let Some(i) = path.iter().position(|p| p == m) {
            return Some(path[i..].iter().cloned().chain([m.to_string()]).collect());
        }
        if !done.insert(m.to_string()) {
            return None;
        }
        path.push(m.to_string());
        for next in imports.get(m).into_iter().flatten() {
            if let Some(c) = circle(next, imports, path, done) {
                return Some(c);
            }
        }
        path.pop();
        None
    }
    let mut done = Default::default();
    for module in imports.keys() {
        if let Some(c) = circle(module, imports, &mut Vec::new(), &mut done) {
            panic!("the app's modules import in a circle: {}", c.join(" → "));
        }
    }
}

#[test]
fn the_word_splitter_and_the_extraction_behave() {
    assert_eq!(
        shell_words(r#"nbv run --planner-params '{"a": 1}' x"#),
        ["nbv", "run", "--planner-params", r#"{"a": 1}"#, "x"]
    );
    let text = "see `nbv run --views 5` and\n```sh\nnbv report a.jsonl   # the tables\n```\n";
    assert_eq!(quoted_commands(text), ["nbv run --views 5", "nbv report a.jsonl"]);
    assert!(nbv_app::cli::check_args(["nbv", "run", "--viewz", "3"]).is_err());
}

/// The words of `text` that read as an abbreviated or full commit hash: 7 to 40 lowercase hex
/// digits, with at least one digit and one letter.
fn commit_like_words(text: &str) -> Vec<&str> {
    text.split(|c: char| !c.is_ascii_alphanumeric())
        .filter(|w| {
            (7..=40).contains(&w.len())
                && w.chars().all(|c| c.is_ascii_digit() || ('a'..='f').contains(&c))
                && w.chars().any(|c| c.is_ascii_digit())
                && w.chars().any(|c| c.is_ascii_alphabetic())
        })
        .collect()
}

/// User pages say how to use the software and what it gives; which commit measured what is the
/// notebook's (docs/notes).
#[test]
fn no_user_page_names_a_commit() {
    assert_eq!(commit_like_words("rerun at 5562c25, since 06f453e; not 1048576 or deadbeef"), ["5562c25", "06f453e"]);
    let mut pages = user_pages();
    pages.push(root().join("python/README.md"));
    for page in pages {
        let text = std::fs::read_to_string(&page).unwrap();
        let found = commit_like_words(&text);
        assert!(found.is_empty(), "{} names commits {found:?}: move what they date to docs/notes/", page.display());
    }
}
