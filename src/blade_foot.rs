//! The blade's foot in the camera's image: where the blade's plate enters the foam's top face.
//!
//! The eye-in-hand camera looks at the dots from beside the blade's plane, so it also sees the
//! plate standing above the top face: the face toward the camera meets the foam along the foot
//! line, the bright foam on the camera's side above it in the image, the darker steel below.
//! Seen in the same image as the dots, the foot says where the blade really is relative to the
//! cut line, free (to first order) of the camera's mounting error, the arm's joint zeros and the
//! blade's mounting, which move the dots and the foot together (`control::vision` uses it).
//!
//! The detector knows nothing of the scene: in every `column_step`-th column it scans from the
//! bottom of the image up for every rising step of at least `min_contrast` grey levels over
//! `2 * half_step_px` rows (darker below, brighter above), and locates the edge to a fraction of
//! a row from the grey levels across the step, scaled between the means of its two sides (over
//! `side_px` rows beyond it): the edge lies as many rows below the window's top as the window
//! holds rows' worth of the bright side. In a column that crosses the plate one of them is the
//! foot line; the others (a dot's upper rim, the plate's top against the dark beyond the block)
//! the controller rejects by where they lie on the top face: it predicts the foot from the
//! kinematics within a few millimetres.
#![allow(non_snake_case)]

use crate::cell::GrayImage;

/// How the detector looks for the foot line (defaults: every 4th column, a step of >= 30 grey
/// levels over 4 rows, sides of 4 rows, 4 px kept from the image's border).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FootParams {
    pub column_step: usize,
    pub min_contrast: f64,
    pub half_step_px: usize,
    pub side_px: usize,
    pub border_px: usize,
}

impl Default for FootParams {
    fn default() -> Self {
        FootParams {
            column_step: 4,
            min_contrast: 30.0,
            half_step_px: 2,
            side_px: 4,
            border_px: 4,
        }
    }
}

/// Most candidates returned for one frame.
pub const MAX_CANDIDATES: usize = 512;

/// The foot-line candidates of `img`: (u, v) of every rising step found in the sampled columns
/// (distorted pixel coordinates, pixel centres at integers), bottom up in each column. Bounded
/// work: one pass over the image's rows, at most [`MAX_CANDIDATES`].
///
/// The rows are read in memory order, bottom up (skipping 64-pixel spans of a row where no pixel
/// can pass the step test); each sampled column keeps where its own bottom-up scan stands, so
/// it meets its steps exactly as a scan of the column would.
pub fn detect(img: &GrayImage, p: &FootParams) -> Vec<[f64; 2]> {
    let (w, h) = (img.width as usize, img.height as usize);
    let step = p.column_step.max(1);
    let mut out = Vec::new();
    // Parameters beyond any image's size find nothing (and cannot overflow below).
    let limit = 1 << 16;
    if p.half_step_px > limit || p.side_px > limit || p.border_px > limit {
        return out;
    }
    let (hs, side) = (p.half_step_px.max(1), p.side_px.max(1));
    let reach = hs + side;
    let border = p.border_px;
    if img.data.len() != w * h || h < 2 * (reach + border) + 1 || w <= 2 * border {
        return out;
    }
    let at = |u: usize, v: usize| f64::from(img.data[v * w + u]);
    // The step test g = I(v - hs) - I(v + hs) >= min_contrast on integer g: g >= ceil(min).
    let threshold: i32 = if p.min_contrast.is_nan() {
        // No g is below NaN: every pixel passes, as `g < NaN` is false.
        i32::MIN
    } else {
        p.min_contrast.ceil().clamp(-256.0, 256.0) as i32
    };
    let columns = (w - 2 * border).div_ceil(step);
    let (v_first, v_last) = (h - 1 - border - reach, border + reach);
    // Per column: the rows at or above `cur` are still to scan, bottom up (0 once the column
    // is done: every step found lies at v_last >= 2 or above).
    let mut cur = vec![v_first; columns];
    let (u_lo, u_hi) = (border, border + (columns - 1) * step);
    for v in (v_last..=v_first).rev() {
        let (up, down) = (&img.data[(v - hs) * w..], &img.data[(v + hs) * w..]);
        let mut a = u_lo;
        while a <= u_hi {
            let b = (a + SPAN).min(u_hi + 1);
            // A span can pass only if its largest rise does (rises are >= 0: thresholds of
            // 0 and below pass everywhere).
            let rise = largest_rise(&up[a..b], &down[a..b]);
            if threshold <= 0 || i32::from(rise) >= threshold {
                let (ka, kb) = ((a - border).div_ceil(step), (b - border).div_ceil(step));
                for (k, scan) in cur.iter_mut().enumerate().take(kb).skip(ka) {
                    let u = border + k * step;
                    if v > *scan || i32::from(up[u]) - i32::from(down[u]) < threshold {
                        continue;
                    }
                    let g = at(u, v - hs) - at(u, v + hs);
                    // Climb to the strongest step of this edge.
                    let mut best = v;
                    let mut best_g = g;
                    while best > border + reach {
                        let g2 = at(u, best - 1 - hs) - at(u, best - 1 + hs);
                        if g2 <= best_g {
                            break;
                        }
                        best -= 1;
                        best_g = g2;
                    }
                    if let Some(vc) = crossing(&at, u, best, hs, side, p.min_contrast) {
                        out.push([u as f64, vc]);
                    }
                    // Past this edge and its bright side (the column is done near the top).
                    *scan = if best < border + reach + reach {
                        0
                    } else {
                        best - reach
                    };
                }
            }
            a = b;
        }
    }
    // Column by column, each bottom up (a stable sort of the rows' order), the first
    // MAX_CANDIDATES.
    out.sort_by(|p, q| p[0].total_cmp(&q[0]));
    out.truncate(MAX_CANDIDATES);
    out
}

/// Pixels of a row whose largest rise [`detect`] tests at once before it looks at its sampled
/// columns.
const SPAN: usize = 64;

/// The largest `up - down` (0 where none is positive) of two rows of pixels; whole spans of
/// [`SPAN`] pixels as fixed-size arrays (the compiler's vector code for them).
fn largest_rise(up: &[u8], down: &[u8]) -> u8 {
    if let (Ok(a), Ok(b)) = (<&[u8; SPAN]>::try_from(up), <&[u8; SPAN]>::try_from(down)) {
        let mut m = 0u8;
        for i in 0..SPAN {
            m = m.max(a[i].saturating_sub(b[i]));
        }
        return m;
    }
    up.iter()
        .zip(down)
        .map(|(x, y)| x.saturating_sub(*y))
        .max()
        .unwrap_or(0)
}

/// The edge's row in column `u` around the step at `v`: with `lo` the mean grey level below it
/// (rows v+hs+1 .. v+hs+side) and `hi` above it (rows v-hs-side .. v-hs-1), the rows
/// v-hs .. v+hs hold `sum (g - lo) / (hi - lo)` rows' worth of the bright side, so the edge lies
/// that far below the window's top (v - hs - 1/2). Exact for an area-sampled step, unbiased
/// under a symmetric blur the window covers. None when the two sides differ by less than half
/// `min_contrast`; the row is clamped to the window.
fn crossing(
    at: &impl Fn(usize, usize) -> f64,
    u: usize,
    v: usize,
    hs: usize,
    side: usize,
    min_contrast: f64,
) -> Option<f64> {
    let below = (1..=side).map(|k| at(u, v + hs + k)).sum::<f64>() / side as f64;
    let above = (1..=side).map(|k| at(u, v - hs - k)).sum::<f64>() / side as f64;
    // Not a step between two levels (a thin bright line, texture): no edge.
    if above - below < min_contrast / 2.0 {
        return None;
    }
    let bright: f64 = (v - hs..=v + hs)
        .map(|r| (at(u, r) - below) / (above - below))
        .sum();
    let top = v as f64 - hs as f64 - 0.5;
    let vc = top + bright.clamp(0.0, (2 * hs + 1) as f64);
    vc.is_finite().then_some(vc)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A column image: `dark` below the (sub-pixel) row `edge`, `bright` above, the transition
    /// a linear ramp one pixel wide (the area-sampled step).
    fn step_image(w: u32, h: u32, edge: f64, dark: u8, bright: u8) -> GrayImage {
        let mut data = vec![0u8; (w * h) as usize];
        for v in 0..h as usize {
            // Pixel v covers [v - 0.5, v + 0.5]; its share above the edge is bright.
            let above = (edge - (v as f64 - 0.5)).clamp(0.0, 1.0);
            let g = above * f64::from(bright) + (1.0 - above) * f64::from(dark);
            for u in 0..w as usize {
                data[v * w as usize + u] = g.round() as u8;
            }
        }
        GrayImage {
            width: w,
            height: h,
            data,
        }
    }

    #[test]
    fn finds_a_sub_pixel_step_in_every_sampled_column() {
        for edge in [100.0, 100.25, 100.5, 137.8] {
            // Dark below means: rows v > edge are dark.
            let img = step_image(64, 240, edge, 130, 190);
            let pts = detect(&img, &FootParams::default());
            assert_eq!(pts.len(), (64_usize - 2 * 4).div_ceil(4), "{edge}");
            for [u, v] in &pts {
                // The midpoint crossing of an area-sampled step lies on the edge.
                assert!(
                    (v - edge).abs() < 0.02,
                    "edge {edge}: found {v} at column {u}"
                );
            }
        }
    }

    #[test]
    fn a_falling_step_or_a_weak_one_is_not_a_foot() {
        // Bright below, dark above: the far edge of the block, not the plate.
        let mut img = step_image(32, 200, 90.0, 190, 70);
        assert!(detect(&img, &FootParams::default()).is_empty());
        // A step under the contrast threshold (texture).
        img = step_image(32, 200, 90.0, 180, 200);
        assert!(detect(&img, &FootParams::default()).is_empty());
        // Parameters beyond any image find nothing; a step of every column, one column.
        let step = step_image(32, 200, 90.0, 130, 190);
        for p in [
            FootParams {
                half_step_px: usize::MAX,
                ..FootParams::default()
            },
            FootParams {
                side_px: usize::MAX,
                ..FootParams::default()
            },
            FootParams {
                border_px: usize::MAX,
                ..FootParams::default()
            },
        ] {
            assert!(detect(&step, &p).is_empty());
        }
        let wide = FootParams {
            column_step: usize::MAX,
            ..FootParams::default()
        };
        assert_eq!(detect(&step, &wide).len(), 1);
        // A one-row bright line on a dark ground: steps on both sides of it, no level on either
        // side of an edge; whatever is returned lies within the image.
        let mut line = step_image(32, 200, 0.0, 100, 100);
        for u in 0..32 {
            line.data[120 * 32 + u] = 255;
        }
        for [_, v] in detect(&line, &FootParams::default()) {
            assert!((110.0..130.0).contains(&v), "{v}");
        }
        // Malformed images give nothing, never a panic.
        img.data.truncate(10);
        assert!(detect(&img, &FootParams::default()).is_empty());
        let tiny = GrayImage {
            width: 3,
            height: 3,
            data: vec![0; 9],
        };
        assert!(detect(&tiny, &FootParams::default()).is_empty());
    }

    #[test]
    fn every_rising_step_is_returned_once() {
        // Plate below row 150, foam above; a dot (dark rows 60-80) higher up; the background
        // (dark) below row 185 under the plate's top edge: three rising steps, bottom up.
        let mut img = step_image(16, 220, 150.0, 130, 190);
        for v in 60..80 {
            for u in 0..16 {
                img.data[v * 16 + u] = 35;
            }
        }
        for v in 185..220 {
            for u in 0..16 {
                img.data[v * 16 + u] = 70;
            }
        }
        let pts = detect(&img, &FootParams::default());
        let columns = (16_usize - 2 * 4).div_ceil(4);
        assert_eq!(pts.len(), 3 * columns, "{pts:?}");
        // The hard steps of the dot and the background sit at pixel borders.
        for want in [184.5, 150.0, 59.5] {
            let found: Vec<f64> = pts
                .iter()
                .map(|p| p[1])
                .filter(|v| (v - want).abs() < 0.05)
                .collect();
            assert_eq!(found.len(), columns, "step near {want}: {pts:?}");
        }
    }
}
