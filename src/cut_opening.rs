//! The cut's opening under the pull: the "cutting valley" the pulling robot opens (paper Section
//! IV, the pulling robot "opens up the cutting valley"; Section III-B, eq. 6: the opening is what
//! lowers the friction on the blade).
//!
//! The material's stiffness k (the plan's `material.stiffness`, F = k w delta) holds the pull F
//! over the block's height h, so far from uncut material the cut stands open by
//! delta_inf = F / (k h). Towards uncut material it closes with a crack tip's profile,
//! delta(r) = delta_inf sqrt(min(r, h) / h), r the distance to the nearest uncut material.
//!
//! One law, two users with their own numbers: the simulated material (its friction and the
//! displacement of its dots) evaluates it with the simulated world's stiffness, pull and cut,
//! and the vision controller with the plan's stiffness, the planned pull and the depth its own
//! passages reached (`control::opening`).

/// delta_inf = F / (k h): the cut's opening far from uncut material (m), for a pull of `pull_n`
/// (N) against a stiffness of `stiffness` (N/m^2) over a height `h` (m). 0 for no pull or
/// anything not finite or not positive.
pub fn opening_far_m(pull_n: f64, stiffness: f64, h: f64) -> f64 {
    let far = pull_n / (stiffness * h);
    if pull_n > 0.0 && stiffness > 0.0 && h > 0.0 && far.is_finite() {
        far
    } else {
        0.0
    }
}

/// delta(r) = delta_inf sqrt(min(r, h) / h): the opening (m) at a distance `r` (m) from the
/// nearest uncut material (0 for r <= 0 or not finite).
pub fn opening_m(pull_n: f64, stiffness: f64, h: f64, r: f64) -> f64 {
    let far = opening_far_m(pull_n, stiffness, h);
    if far > 0.0 && r > 0.0 && r.is_finite() {
        far * (r.min(h) / h).sqrt()
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_blocks_opening_in_closed_form() {
        // 8 N over a 100 mm high foam of 20 kPa: 8 / (2e4 * 0.1) = 4 mm far from uncut material.
        assert!((opening_far_m(8.0, 2.0e4, 0.1) - 4.0e-3).abs() < 1e-15);
        // A quarter of the height from it: half that (sqrt(1/4)); beyond h, all of it.
        assert!((opening_m(8.0, 2.0e4, 0.1, 0.025) - 2.0e-3).abs() < 1e-15);
        assert!((opening_m(8.0, 2.0e4, 0.1, 0.3) - 4.0e-3).abs() < 1e-15);
        // At the uncut material, without a pull, or with nonsense: closed.
        for (f, k, h, r) in [
            (8.0, 2.0e4, 0.1, 0.0),
            (8.0, 2.0e4, 0.1, -1.0),
            (0.0, 2.0e4, 0.1, 0.05),
            (-8.0, 2.0e4, 0.1, 0.05),
            (8.0, 0.0, 0.1, 0.05),
            (f64::NAN, 2.0e4, 0.1, 0.05),
            (8.0, 2.0e4, 0.1, f64::NAN),
            (8.0, 2.0e4, 0.0, 0.05),
        ] {
            assert_eq!(opening_m(f, k, h, r), 0.0, "{f} {k} {h} {r}");
        }
    }
}
