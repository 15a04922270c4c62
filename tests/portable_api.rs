//! No x86-only public API (issue 28): in every crate of the repository, no item reachable
//! from outside its crate (`pub`, inside `pub` modules only) exists on x86-64 but not on
//! aarch64, by its own `#[cfg]` or an enclosing module's. What is used is checked by the
//! aarch64 cross build itself (`scripts/aarch64.sh` builds every crate and test for it);
//! what is exposed is checked here, on the sources, so it holds on any host.
//!
//! A `cfg` is read for `target_arch` only (`all`, `any`, `not` over it); any other predicate
//! (`feature`, `test`, `target_feature`, ...) may be either, so an item is x86-only when its
//! `cfg` can hold on x86-64 and cannot on aarch64.

use std::fs;
use std::path::{Path, PathBuf};

use syn::punctuated::Punctuated;
use syn::{Attribute, Item, Meta, Token, Visibility};

/// What a `cfg` predicate is on one architecture.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Holds {
    Yes,
    No,
    Maybe,
}

fn holds(meta: &Meta, arch: &str) -> Holds {
    let list = |m: &syn::MetaList| {
        m.parse_args_with(Punctuated::<Meta, Token![,]>::parse_terminated)
            .map(|p| p.into_iter().map(|m| holds(&m, arch)).collect::<Vec<_>>())
            .unwrap_or_default()
    };
    match meta {
        Meta::NameValue(nv) if nv.path.is_ident("target_arch") => match &nv.value {
            syn::Expr::Lit(syn::ExprLit {
                lit: syn::Lit::Str(s),
                ..
            }) if s.value() == arch => Holds::Yes,
            _ => Holds::No,
        },
        Meta::List(m) if m.path.is_ident("all") => {
            let v = list(m);
            if v.contains(&Holds::No) {
                Holds::No
            } else if v.iter().all(|h| *h == Holds::Yes) {
                Holds::Yes
            } else {
                Holds::Maybe
            }
        }
        Meta::List(m) if m.path.is_ident("any") => {
            let v = list(m);
            if v.contains(&Holds::Yes) {
                Holds::Yes
            } else if v.iter().all(|h| *h == Holds::No) {
                Holds::No
            } else {
                Holds::Maybe
            }
        }
        Meta::List(m) if m.path.is_ident("not") => match list(m).as_slice() {
            [Holds::Yes] => Holds::No,
            [Holds::No] => Holds::Yes,
            _ => Holds::Maybe,
        },
        _ => Holds::Maybe,
    }
}

/// Whether the item's `#[cfg]`s make it exist on x86-64 and never on aarch64.
fn x86_only(attrs: &[Attribute]) -> bool {
    let cfgs: Vec<Meta> = attrs
        .iter()
        .filter(|a| a.path().is_ident("cfg"))
        .filter_map(|a| a.parse_args::<Meta>().ok())
        .collect();
    let on = |arch| {
        cfgs.iter()
            .map(|m| holds(m, arch))
            .fold(Holds::Yes, |a, b| match (a, b) {
                (Holds::No, _) | (_, Holds::No) => Holds::No,
                (Holds::Yes, Holds::Yes) => Holds::Yes,
                _ => Holds::Maybe,
            })
    };
    on("x86_64") != Holds::No && on("aarch64") == Holds::No
}

fn attrs_and_vis(item: &Item) -> Option<(&[Attribute], &Visibility, String)> {
    Some(match item {
        Item::Fn(i) => (&i.attrs[..], &i.vis, format!("fn {}", i.sig.ident)),
        Item::Struct(i) => (&i.attrs[..], &i.vis, format!("struct {}", i.ident)),
        Item::Enum(i) => (&i.attrs[..], &i.vis, format!("enum {}", i.ident)),
        Item::Union(i) => (&i.attrs[..], &i.vis, format!("union {}", i.ident)),
        Item::Trait(i) => (&i.attrs[..], &i.vis, format!("trait {}", i.ident)),
        Item::Type(i) => (&i.attrs[..], &i.vis, format!("type {}", i.ident)),
        Item::Const(i) => (&i.attrs[..], &i.vis, format!("const {}", i.ident)),
        Item::Static(i) => (&i.attrs[..], &i.vis, format!("static {}", i.ident)),
        Item::Mod(i) => (&i.attrs[..], &i.vis, format!("mod {}", i.ident)),
        Item::Use(i) => (&i.attrs[..], &i.vis, "use".to_string()),
        Item::Macro(i) => (&i.attrs[..], &Visibility::Inherited, "macro".to_string()),
        _ => return None,
    })
}

/// Walks one module's items: `public` whether the module is reachable from outside the
/// crate, `x86` whether it exists only on x86-64; `dir` where its child modules' files are,
/// `base` what a `#[path]` on them is relative to (the file's folder at a file's top level).
#[allow(clippy::too_many_arguments)]
fn walk(
    items: &[Item],
    file: &Path,
    dir: &Path,
    base: &Path,
    public: bool,
    x86: bool,
    found: &mut Vec<String>,
) {
    for item in items {
        let Some((attrs, vis, name)) = attrs_and_vis(item) else {
            continue;
        };
        let is_pub = public && matches!(vis, Visibility::Public(_));
        // `#[macro_export]` macros are public wherever they are.
        let exported = matches!(item, Item::Macro(_))
            && attrs.iter().any(|a| a.path().is_ident("macro_export"));
        let only = x86 || x86_only(attrs);
        if (is_pub || exported) && only {
            found.push(format!("{}: {name}", file.display()));
        }
        let Item::Mod(m) = item else { continue };
        if only && !is_pub {
            continue; // nothing inside can be public API
        }
        let ident = m.ident.to_string();
        match &m.content {
            Some((_, inner)) => {
                let inner_dir = dir.join(&ident);
                walk(inner, file, &inner_dir, &inner_dir, is_pub, only, found)
            }
            None => {
                let path = path_attr(attrs).map(|p| base.join(p)).or_else(|| {
                    [
                        dir.join(format!("{ident}.rs")),
                        dir.join(&ident).join("mod.rs"),
                    ]
                    .into_iter()
                    .find(|p| p.is_file())
                });
                let Some(path) = path else { continue };
                let child_dir = if path.ends_with("mod.rs") {
                    path.parent().unwrap().to_path_buf()
                } else {
                    dir.join(&ident)
                };
                let parsed = parse(&path);
                let folder = path.parent().unwrap().to_path_buf();
                walk(
                    &parsed.items,
                    &path,
                    &child_dir,
                    &folder,
                    is_pub,
                    only,
                    found,
                );
            }
        }
    }
}

fn path_attr(attrs: &[Attribute]) -> Option<String> {
    attrs.iter().find_map(|a| match &a.meta {
        Meta::NameValue(nv) if nv.path.is_ident("path") => match &nv.value {
            syn::Expr::Lit(syn::ExprLit {
                lit: syn::Lit::Str(s),
                ..
            }) => Some(s.value()),
            _ => None,
        },
        _ => None,
    })
}

fn parse(path: &Path) -> syn::File {
    let text = fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    syn::parse_file(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The x86-only public items of the crate at `root` (its `src/lib.rs` and `src/main.rs`).
fn x86_only_api(root: &Path) -> Vec<String> {
    let mut found = Vec::new();
    let src = root.join("src");
    for entry in ["lib.rs", "main.rs"] {
        let file = src.join(entry);
        if file.is_file() {
            walk(
                &parse(&file).items,
                &file,
                &src,
                &src,
                true,
                false,
                &mut found,
            );
        }
    }
    found
}

/// Every crate of the repository, found on disk: the root package and every top-level
/// directory with a `Cargo.toml` and a `src/`.
fn crates(repo: &Path) -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = fs::read_dir(repo)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("Cargo.toml").is_file() && p.join("src").is_dir())
        .collect();
    dirs.sort();
    dirs.insert(0, repo.to_path_buf());
    dirs
}

#[test]
fn no_crate_has_public_api_that_exists_only_on_x86_64() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let all = crates(repo);
    assert!(all.len() > 10, "found only {all:?}");
    let found: Vec<String> = all.iter().flat_map(|c| x86_only_api(c)).collect();
    assert!(
        found.is_empty(),
        "public items that exist only on x86-64 (give them an aarch64 path or make them \
         crate-private):\n{}",
        found.join("\n")
    );
}

#[test]
fn the_check_sees_x86_only_public_items_and_nothing_else() {
    let file: syn::File = syn::parse_quote! {
        #[cfg(target_arch = "x86_64")]
        pub fn flagged() {}
        #[cfg(all(target_arch = "x86_64", feature = "std"))]
        pub struct AlsoFlagged;
        #[cfg(not(target_arch = "aarch64"))]
        pub const FLAGGED_TOO: u8 = 0;
        #[cfg(target_arch = "x86_64")]
        pub mod fast { pub fn inside() {} }
        #[cfg(target_arch = "x86_64")]
        pub(crate) fn crate_only() {}
        #[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
        pub fn both() {}
        #[cfg(feature = "std")]
        pub fn any_arch() {}
        #[cfg(target_arch = "x86_64")]
        mod private { pub fn unreachable() {} }
        mod hidden { #[cfg(target_arch = "x86_64")] pub fn not_reachable() {} }
    };
    let mut found = Vec::new();
    let here = Path::new("inline.rs");
    walk(
        &file.items,
        here,
        Path::new("."),
        Path::new("."),
        true,
        false,
        &mut found,
    );
    let names: Vec<&str> = found
        .iter()
        .map(|f| f.rsplit(": ").next().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "fn flagged",
            "struct AlsoFlagged",
            "const FLAGGED_TOO",
            "mod fast",
            "fn inside"
        ]
    );
}
