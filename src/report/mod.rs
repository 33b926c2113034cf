//! report (wip)
