//! Where default paths resolve: from the project, not from the working directory alone, so that
//! `softcut bench` or `softcut dry-run PLAN` behave the same from any directory.
//!
//! The project is `$SOFTCUT_PROJECT` when set; else the nearest directory, at or above a start
//! directory, that holds both `tasks/` and `calibrations/` (the layout of this repository; a
//! plan names its calibrations relative to itself). A run's start is the plan's own directory
//! and its fallback the working directory; bench's start is the working directory and its
//! fallback the source tree this binary was built from.

use std::path::{Path, PathBuf};

/// Environment variable naming the project directory (overrides the search).
pub const PROJECT_ENV: &str = "SOFTCUT_PROJECT";

/// The plan `softcut bench` measures when given none, relative to the project.
pub const BENCH_DEFAULT_PLAN: &str = "tasks/foam-block.yaml";

/// The source tree this binary was built from (it may no longer exist).
const BUILD_TREE: &str = env!("CARGO_MANIFEST_DIR");

fn is_project(dir: &Path) -> bool {
    dir.join("tasks").is_dir() && dir.join("calibrations").is_dir()
}

/// `$SOFTCUT_PROJECT` when set and not empty.
fn from_env() -> Option<PathBuf> {
    std::env::var_os(PROJECT_ENV)
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
}

/// The nearest directory at or above `start` that is a project.
fn search_up(start: &Path) -> Option<PathBuf> {
    let start = if start.as_os_str().is_empty() {
        Path::new(".")
    } else {
        start
    };
    let abs = std::path::absolute(start).ok()?;
    abs.ancestors()
        .find(|d| is_project(d))
        .map(Path::to_path_buf)
}

/// The parent directory of default run directories for a run of `plan`: `<project>/runs`, the
/// project searched from the plan's directory; `runs` in the working directory without one.
pub fn runs_dir(plan: &Path) -> PathBuf {
    let project = from_env().or_else(|| search_up(plan.parent().unwrap_or(Path::new(""))));
    match project {
        Some(p) => p.join("runs"),
        None => PathBuf::from("runs"),
    }
}

/// Where a project-relative default file is: in the project searched from the working
/// directory, else in the tree softcut was built from; `Err` lists the places looked in.
pub fn project_file(rel: &str) -> Result<PathBuf, String> {
    let mut looked = Vec::new();
    let candidates = [
        from_env(),
        search_up(Path::new(".")),
        Some(PathBuf::from(BUILD_TREE)),
    ];
    let env_set = candidates[0].is_some();
    for (i, dir) in candidates.into_iter().enumerate() {
        let Some(dir) = dir else { continue };
        let f = dir.join(rel);
        if f.is_file() {
            return Ok(f);
        }
        looked.push(f.display().to_string());
        // $SOFTCUT_PROJECT is the answer when set: no fallback behind the user's back.
        if i == 0 && env_set {
            break;
        }
    }
    Err(format!(
        "no `{rel}` found (looked in {}); give the file explicitly or set {PROJECT_ENV}",
        looked.join(", ")
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_project_is_found_above_a_plan_and_runs_go_there() {
        let t = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let root = t.path();
        std::fs::create_dir_all(root.join("tasks/sub")).unwrap_or_else(|e| panic!("{e}"));
        std::fs::create_dir_all(root.join("calibrations")).unwrap_or_else(|e| panic!("{e}"));
        let found = search_up(&root.join("tasks/sub"));
        assert_eq!(
            found.and_then(|p| p.canonicalize().ok()),
            root.canonicalize().ok()
        );
        // A directory without the layout, and none above it (the temp dir's parents are not
        // projects): no project.
        let lone = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(search_up(lone.path()), None);
    }
}
