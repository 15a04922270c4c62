//! File-level import cycles of every crate in the repository: the strongly connected
//! components of the graph "file A names something in file B" (`crate::`, `super::`, `self::`
//! paths and paths through a file's own child modules, in `use` items, in code and in macro
//! bodies). A component of more than [`MAX_FILES`] files is a knot: no file in it can be
//! read, changed or tested without the others.
//!
//! Every crate's components are printed (`cargo test --test module_cycles -- --nocapture`);
//! any knot, in any crate, fails the test.

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

use proc_macro2::{TokenStream, TokenTree};
use syn::visit::Visit;

/// The largest import circle allowed, in files.
const MAX_FILES: usize = 3;

/// Every crate of the repository: the root package and every top-level directory with a
/// `Cargo.toml` and a `src/` (workspace members and the crates with workspaces of their own,
/// `firmware/` and `sim-py/`), found on disk so that a new crate cannot be left out.
fn crates(repo: &Path) -> Vec<String> {
    let mut names = vec![".".to_string()];
    let mut dirs: Vec<String> = fs::read_dir(repo)
        .unwrap_or_else(|e| panic!("{}: {e}", repo.display()))
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("Cargo.toml").is_file() && e.path().join("src").is_dir())
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|n| n != "target")
        .collect();
    dirs.sort();
    names.extend(dirs);
    names
}

/// A module path from the crate root (`[]` is the root).
type ModPath = Vec<String>;

/// One crate's source files and the module each file (or inline module) is.
struct Crate {
    files: Vec<PathBuf>,
    /// Module path -> the file that holds it (inline modules map to their file).
    modules: BTreeMap<ModPath, usize>,
    /// Per file: the paths it names, each with the module it is named in.
    refs: Vec<Vec<(ModPath, Vec<String>)>>,
}

fn parse(path: &Path) -> syn::File {
    let text = fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    syn::parse_file(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The `#[path = "..."]` of a `mod` item, if any.
fn path_attr(attrs: &[syn::Attribute]) -> Option<String> {
    attrs.iter().find_map(|a| match &a.meta {
        syn::Meta::NameValue(nv) if nv.path.is_ident("path") => match &nv.value {
            syn::Expr::Lit(syn::ExprLit {
                lit: syn::Lit::Str(s),
                ..
            }) => Some(s.value()),
            _ => None,
        },
        _ => None,
    })
}

impl Crate {
    fn load(root: &Path) -> Crate {
        let mut c = Crate {
            files: Vec::new(),
            modules: BTreeMap::new(),
            refs: Vec::new(),
        };
        let src = root.join("src");
        for entry in ["lib.rs", "main.rs"] {
            let file = src.join(entry);
            if file.exists() {
                c.add_file(&file, Vec::new(), src.clone());
            }
        }
        c
    }

    /// Adds `file` as module `path`, its child files searched for under `dir`.
    fn add_file(&mut self, file: &Path, path: ModPath, dir: PathBuf) {
        let idx = self.files.len();
        self.files.push(file.to_path_buf());
        self.refs.push(Vec::new());
        let ast = parse(file);
        self.add_items(idx, &ast.items, path, dir);
    }

    /// `items` of module `path` in file `idx`; `dir` is where its child files are.
    fn add_items(&mut self, idx: usize, items: &[syn::Item], path: ModPath, dir: PathBuf) {
        self.modules.insert(path.clone(), idx);
        let mut refs = Refs {
            scope: path.clone(),
            out: Vec::new(),
        };
        for item in items {
            if let syn::Item::Mod(m) = item {
                let name = m.ident.to_string();
                let mut child = path.clone();
                child.push(name.clone());
                for attr in &m.attrs {
                    refs.visit_attribute(attr);
                }
                match &m.content {
                    Some((_, inner)) => self.add_items(idx, inner, child, dir.join(&name)),
                    None => {
                        // `#[path]` is relative to the declaring file's own folder.
                        let here = self.files[idx]
                            .parent()
                            .unwrap_or(Path::new(""))
                            .to_path_buf();
                        let file = match path_attr(&m.attrs) {
                            Some(p) => here.join(p),
                            None if dir.join(format!("{name}.rs")).exists() => {
                                dir.join(format!("{name}.rs"))
                            }
                            None => dir.join(&name).join("mod.rs"),
                        };
                        self.add_file(&file, child, dir.join(&name));
                    }
                }
            } else {
                refs.visit_item(item);
            }
        }
        self.refs[idx].extend(refs.out);
    }

    /// The file a path named in module `scope` leads to, if it names a module of this crate.
    fn resolve(&self, scope: &[String], segs: &[String]) -> Option<usize> {
        let first = segs.first()?;
        let (mut cur, rest): (ModPath, &[String]) = match first.as_str() {
            "crate" => (Vec::new(), &segs[1..]),
            "super" | "self" => (scope.to_vec(), segs),
            // A bare path counts only through a child module of its own (two segments at
            // least, so that a variable named like a module is not one).
            _ if segs.len() >= 2 => {
                let mut child = scope.to_vec();
                child.push(first.clone());
                if !self.modules.contains_key(&child) {
                    return None;
                }
                (scope.to_vec(), segs)
            }
            _ => return None,
        };
        for seg in rest {
            match seg.as_str() {
                "super" => {
                    cur.pop();
                }
                "self" => {}
                _ => {
                    let mut next = cur.clone();
                    next.push(seg.clone());
                    if self.modules.contains_key(&next) {
                        cur = next;
                    } else {
                        break;
                    }
                }
            }
        }
        self.modules.get(&cur).copied()
    }

    /// The file graph: `edges[a]` holds every other file that file `a` names.
    fn edges(&self) -> Vec<BTreeSet<usize>> {
        self.refs
            .iter()
            .enumerate()
            .map(|(a, refs)| {
                refs.iter()
                    .filter_map(|(scope, segs)| self.resolve(scope, segs))
                    .filter(|&b| b != a)
                    .collect()
            })
            .collect()
    }
}

/// Collects the paths a file names, with the (inline) module each is named in.
struct Refs {
    scope: ModPath,
    out: Vec<(ModPath, Vec<String>)>,
}

impl Refs {
    fn push(&mut self, segs: Vec<String>) {
        self.out.push((self.scope.clone(), segs));
    }

    fn use_tree(&mut self, prefix: &mut Vec<String>, tree: &syn::UseTree) {
        match tree {
            syn::UseTree::Path(p) => {
                prefix.push(p.ident.to_string());
                self.use_tree(prefix, &p.tree);
                prefix.pop();
            }
            syn::UseTree::Name(n) => self.push(with(prefix, n.ident.to_string())),
            syn::UseTree::Rename(r) => self.push(with(prefix, r.ident.to_string())),
            syn::UseTree::Glob(_) => self.push(prefix.clone()),
            syn::UseTree::Group(g) => g.items.iter().for_each(|t| self.use_tree(prefix, t)),
        }
    }

    /// `crate :: a :: b`-shaped runs of a macro body's tokens.
    fn tokens(&mut self, tokens: TokenStream) {
        let mut run: Vec<String> = Vec::new();
        let mut colons = 0;
        for tt in tokens {
            match tt {
                TokenTree::Ident(i) if run.is_empty() || colons == 2 => {
                    run.push(i.to_string());
                    colons = 0;
                }
                TokenTree::Punct(p) if p.as_char() == ':' && !run.is_empty() && colons < 2 => {
                    colons += 1;
                }
                other => {
                    self.flush(&mut run);
                    colons = 0;
                    match other {
                        TokenTree::Group(g) => self.tokens(g.stream()),
                        TokenTree::Ident(i) => run.push(i.to_string()),
                        _ => {}
                    }
                }
            }
        }
        self.flush(&mut run);
    }

    fn flush(&mut self, run: &mut Vec<String>) {
        if run.len() >= 2 {
            self.push(std::mem::take(run));
        }
        run.clear();
    }
}

fn with(prefix: &[String], last: String) -> Vec<String> {
    let mut v = prefix.to_vec();
    v.push(last);
    v
}

impl<'ast> Visit<'ast> for Refs {
    fn visit_item_use(&mut self, u: &'ast syn::ItemUse) {
        self.use_tree(&mut Vec::new(), &u.tree);
    }

    fn visit_path(&mut self, p: &'ast syn::Path) {
        self.push(p.segments.iter().map(|s| s.ident.to_string()).collect());
        syn::visit::visit_path(self, p);
    }

    // `pub(crate)`, `pub(super)`: who may see an item, not what it names.
    fn visit_visibility(&mut self, _: &'ast syn::Visibility) {}

    fn visit_macro(&mut self, m: &'ast syn::Macro) {
        self.tokens(m.tokens.clone());
        syn::visit::visit_macro(self, m);
    }

    fn visit_item_mod(&mut self, m: &'ast syn::ItemMod) {
        // Inline modules nested in functions or blocks: their own scope.
        self.scope.push(m.ident.to_string());
        syn::visit::visit_item_mod(self, m);
        self.scope.pop();
    }
}

/// Tarjan's strongly connected components of more than one node, each sorted.
fn components(edges: &[BTreeSet<usize>]) -> Vec<Vec<usize>> {
    struct State<'a> {
        edges: &'a [BTreeSet<usize>],
        index: Vec<Option<usize>>,
        low: Vec<usize>,
        on_stack: Vec<bool>,
        stack: Vec<usize>,
        next: usize,
        out: Vec<Vec<usize>>,
    }
    fn visit(s: &mut State, v: usize) {
        s.index[v] = Some(s.next);
        s.low[v] = s.next;
        s.next += 1;
        s.stack.push(v);
        s.on_stack[v] = true;
        for &w in s.edges[v].iter() {
            match s.index[w] {
                None => {
                    visit(s, w);
                    s.low[v] = s.low[v].min(s.low[w]);
                }
                Some(i) if s.on_stack[w] => s.low[v] = s.low[v].min(i),
                Some(_) => {}
            }
        }
        if Some(s.low[v]) == s.index[v] {
            let mut comp = Vec::new();
            while let Some(w) = s.stack.pop() {
                s.on_stack[w] = false;
                comp.push(w);
                if w == v {
                    break;
                }
            }
            if comp.len() > 1 {
                comp.sort_unstable();
                s.out.push(comp);
            }
        }
    }
    let n = edges.len();
    let mut s = State {
        edges,
        index: vec![None; n],
        low: vec![0; n],
        on_stack: vec![false; n],
        stack: Vec::new(),
        next: 0,
        out: Vec::new(),
    };
    for v in 0..n {
        if s.index[v].is_none() {
            visit(&mut s, v);
        }
    }
    s.out.sort_by_key(|c| std::cmp::Reverse(c.len()));
    s.out
}

/// Each crate's import circles, as lists of files relative to the repository.
fn circles(repo: &Path) -> Vec<(String, Vec<Vec<String>>)> {
    crates(repo)
        .into_iter()
        .map(|name| {
            let c = Crate::load(&repo.join(&name));
            let rel = |i: usize| {
                let p = &c.files[i];
                p.strip_prefix(repo).unwrap_or(p).display().to_string()
            };
            if let Ok(want) = std::env::var("MODULE_CYCLES_EDGES") {
                for (a, out) in c.edges().iter().enumerate() {
                    if rel(a).contains(&want) {
                        let to: Vec<String> = out.iter().map(|&b| rel(b)).collect();
                        println!("{} -> {}", rel(a), to.join(" "));
                    }
                }
            }
            let comps = components(&c.edges())
                .into_iter()
                .map(|comp| comp.into_iter().map(rel).collect())
                .collect();
            (name, comps)
        })
        .collect()
}

#[test]
fn no_crate_has_an_import_circle_of_more_than_three_files() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut knots = Vec::new();
    for (name, comps) in circles(repo) {
        println!("{name}: {} import circle(s)", comps.len());
        for comp in &comps {
            println!("  {} files: {}", comp.len(), comp.join(" "));
            if comp.len() > MAX_FILES {
                knots.push(format!("{name}: {}", comp.join(" ")));
            }
        }
    }
    assert!(
        knots.is_empty(),
        "import circles of more than {MAX_FILES} files:\n{}",
        knots.join("\n")
    );
}

/// The checker itself on a crate written for it: it must find the circle it contains, and
/// nothing in a tree that only points one way.
#[test]
fn the_checker_finds_a_planted_circle_and_nothing_else() {
    let dir = std::env::temp_dir().join(format!("module_cycles_{}", std::process::id()));
    let src = dir.join("src");
    fs::create_dir_all(src.join("b")).unwrap();
    let write = |p: &str, text: &str| fs::write(src.join(p), text).unwrap();
    write("lib.rs", "mod a;\nmod b;\nmod c;\nmod d;\npub use a::A;\n");
    write("a.rs", "use crate::b::inner::B;\npub struct A(B);\n");
    write("b/mod.rs", "pub mod inner;\n");
    write("b/inner.rs", "pub struct B(crate::c::C);\n");
    write(
        "c.rs",
        "pub struct C;\nfn f() { let _ = crate::a::A; }\nmod tests { use super::*; }\n",
    );
    write(
        "d.rs",
        "use super::c::C;\nmacro_rules! m { () => { $crate::c::C } }\n",
    );
    let c = Crate::load(&dir);
    let name = |i: usize| c.files[i].strip_prefix(&src).unwrap().display().to_string();
    let comps: Vec<Vec<String>> = components(&c.edges())
        .into_iter()
        .map(|comp| comp.into_iter().map(name).collect())
        .collect();
    fs::remove_dir_all(&dir).unwrap();
    assert_eq!(comps, vec![vec!["a.rs", "b/inner.rs", "c.rs"]]);
}
