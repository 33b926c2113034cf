//! Which binary this is: the crate version, the git commit it was built from (with whether the
//! files that go into the binary differed from it) and the build profile, set by build.rs. `softcut --version`
//! prints [`LONG_VERSION`]; every recording carries the same in its `softcut.run` metadata.

/// The crate version (Cargo.toml).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
/// The full commit hash, or `unknown` (a tarball without `.git`, no `SOFTCUT_GIT_COMMIT`).
pub const GIT_COMMIT: &str = env!("SOFTCUT_GIT_COMMIT");
/// `true` when the binary's inputs (src/, tasks/, Cargo.toml, Cargo.lock, build.rs) had
/// uncommitted or untracked changes, `false` when they were the commit's, `unknown` without git.
pub const GIT_DIRTY: &str = env!("SOFTCUT_GIT_DIRTY");
/// Cargo's profile: `release` or `debug`.
pub const PROFILE: &str = env!("SOFTCUT_BUILD_PROFILE");

/// `0.1.0 (commit <40 hex>, dirty: false, release build)`: what `--version` prints after the name.
pub const LONG_VERSION: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    " (commit ",
    env!("SOFTCUT_GIT_COMMIT"),
    ", dirty: ",
    env!("SOFTCUT_GIT_DIRTY"),
    ", ",
    env!("SOFTCUT_BUILD_PROFILE"),
    " build)"
);

/// The short form for one line: `0.1.0 1a2b3c4d5e6f+dirty release` (12 hex digits of the commit).
pub fn short() -> String {
    let commit = if GIT_COMMIT.len() > 12 {
        &GIT_COMMIT[..12]
    } else {
        GIT_COMMIT
    };
    let dirty = match GIT_DIRTY {
        "true" => "+dirty",
        "false" => "",
        _ => "+unknown-state",
    };
    format!("{VERSION} {commit}{dirty} {PROFILE}")
}
