//! Build identity: the git commit the binary was built from, whether the files that go into the
//! binary differ from that commit, and the build profile, for `softcut --version` and every
//! recording's metadata (see src/build_info.rs).
//!
//! From a tarball without `.git` (or without git installed) the commit is `SOFTCUT_GIT_COMMIT`
//! if the packager set it, else `unknown`, and the dirty flag is `unknown`: the build never
//! fails for want of git.
//!
//! Re-run only when it can change the answer: the inputs of the binary (their changes make the
//! crate rebuild anyway), the HEAD file and the refs (a commit, a checkout). Not the index: `git
//! status` may rewrite it, which would re-run this script, and rebuild the crate, every time.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The files whose content goes into the binary: what "dirty" is about (a changed README does
/// not change the binary). `tasks/foam-block.yaml` is compiled in (`include_bytes!`).
const INPUTS: [&str; 5] = ["src", "tasks", "Cargo.toml", "Cargo.lock", "build.rs"];

fn manifest_dir() -> PathBuf {
    PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap_or_default())
}

fn git(args: &[&str]) -> Option<String> {
    // --no-optional-locks: `status` must not write the index (see above).
    let out = Command::new("git")
        .arg("--no-optional-locks")
        .args(args)
        .current_dir(manifest_dir())
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn rerun_if_changed(p: &Path) {
    if p.exists() {
        println!("cargo:rerun-if-changed={}", p.display());
    }
}

fn main() {
    println!("cargo:rerun-if-env-changed=SOFTCUT_GIT_COMMIT");
    for p in INPUTS {
        println!("cargo:rerun-if-changed={p}");
    }
    // The project must be its repository's top level: a tarball unpacked inside some other
    // repository is not that repository's commit.
    let top = git(&["rev-parse", "--show-toplevel"]).map(PathBuf::from);
    let in_repo = match (
        top.and_then(|t| t.canonicalize().ok()),
        manifest_dir().canonicalize(),
    ) {
        (Some(t), Ok(m)) => t == m,
        _ => false,
    };
    let (commit, dirty) = if in_repo {
        // HEAD lives in the git dir (a worktree's own), the branch's ref in the common dir, loose
        // or packed.
        let git_dir = git(&["rev-parse", "--git-dir"]).map(|d| manifest_dir().join(d));
        let common = git(&["rev-parse", "--git-common-dir"]).map(|d| manifest_dir().join(d));
        if let Some(d) = &git_dir {
            rerun_if_changed(&d.join("HEAD"));
        }
        if let Some(d) = &common {
            rerun_if_changed(&d.join("packed-refs"));
            if let Some(r) = git(&["symbolic-ref", "-q", "HEAD"]) {
                rerun_if_changed(&d.join(r));
            }
        }
        let commit = git(&["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".into());
        // Untracked files count too: a new source file not yet added changes the binary.
        let mut args = vec!["status", "--porcelain", "--untracked-files=normal", "--"];
        args.extend(INPUTS);
        let dirty = git(&args)
            .map(|s| if s.is_empty() { "false" } else { "true" })
            .unwrap_or("unknown");
        (commit, dirty)
    } else {
        (
            std::env::var("SOFTCUT_GIT_COMMIT").unwrap_or_else(|_| "unknown".into()),
            "unknown",
        )
    };
    let profile = std::env::var("PROFILE").unwrap_or_else(|_| "unknown".into());
    println!("cargo:rustc-env=SOFTCUT_GIT_COMMIT={commit}");
    println!("cargo:rustc-env=SOFTCUT_GIT_DIRTY={dirty}");
    println!("cargo:rustc-env=SOFTCUT_BUILD_PROFILE={profile}");
}
