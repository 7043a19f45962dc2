//! Binary-image helpers for masks: a chamfer distance transform and connected regions.

/// Approximate Euclidean distance (3-4 chamfer, in pixels) from every pixel to the nearest `true`
/// pixel of `set` (`outside = false`) or to the nearest `false` pixel (`outside = true`).
pub fn distance_to(set: &[bool], w: usize, h: usize, outside: bool) -> Vec<f32> {
    let far = 3 * (w + h) as u32;
    let mut d: Vec<u32> = set.iter().map(|&v| if v != outside { 0 } else { far }).collect();
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let mut v = d[i];
            if x > 0 {
                v = v.min(d[i - 1] + 3);
            }
            if y > 0 {
                v = v.min(d[i - w] + 3);
                if x > 0 {
                    v = v.min(d[i - w - 1] + 4);
                }
                if x + 1 < w {
                    v = v.min(d[i - w + 1] + 4);
                }
            }
            d[i] = v;
        }
    }
    for y in (0..h).rev() {
        for x in (0..w).rev() {
            let i = y * w + x;
            let mut v = d[i];
            if x + 1 < w {
                v = v.min(d[i + 1] + 3);
            }
            if y + 1 < h {
                v = v.min(d[i + w] + 3);
                if x + 1 < w {
                    v = v.min(d[i + w + 1] + 4);
                }
                if x > 0 {
                    v = v.min(d[i + w - 1] + 4);
                }
            }
            d[i] = v;
        }
    }
    d.into_iter().map(|v| v as f32 / 3.0).collect()
}

/// The 4-neighbours of pixel `i` of a row-major image `w` x `h` (None off the image).
pub fn neighbours(i: usize, w: usize, h: usize) -> [Option<usize>; 4] {
    let (x, y) = (i % w, i / w);
    [(x > 0).then(|| i - 1), (x + 1 < w).then(|| i + 1), (y > 0).then(|| i - w), (y + 1 < h).then(|| i + w)]
}

/// The pixels reached from `seeds` through 4-neighbours that `accept` (seeds included only if
/// accepted), as a membership vector.
pub fn flood(w: usize, h: usize, seeds: &[usize], mut accept: impl FnMut(usize) -> bool) -> Vec<bool> {
    let mut out = vec![false; w * h];
    let mut stack = Vec::new();
    for &s in seeds {
        if s < w * h && !out[s] && accept(s) {
            out[s] = true;
            stack.push(s);
        }
    }
    while let Some(i) = stack.pop() {
        for j in neighbours(i, w, h).into_iter().flatten() {
            if !out[j] && accept(j) {
                out[j] = true;
                stack.push(j);
            }
        }
    }
    out
}

/// The `true` pixels of `label` 4-connected to any of `seeds` (seeds that are not `true` are ignored).
pub fn connected_to(label: &[bool], w: usize, h: usize, seeds: &[usize]) -> Vec<bool> {
    flood(w, h, seeds, |i| label[i])
}

/// The 4-connected parts of `set`: per pixel its part's number (0 outside `set`, parts from 1), and
/// each part's size (index 0 unused).
pub fn parts(set: &[bool], w: usize, h: usize) -> (Vec<u32>, Vec<usize>) {
    let mut label = vec![0u32; w * h];
    let mut sizes = vec![0usize];
    let mut stack = Vec::new();
    for start in 0..w * h {
        if !set[start] || label[start] != 0 {
            continue;
        }
        let id = sizes.len() as u32;
        let mut size = 0;
        label[start] = id;
        stack.push(start);
        while let Some(i) = stack.pop() {
            size += 1;
            for j in neighbours(i, w, h).into_iter().flatten() {
                if set[j] && label[j] == 0 {
                    label[j] = id;
                    stack.push(j);
                }
            }
        }
        sizes.push(size);
    }
    (label, sizes)
}

/// Bounding box (x0, y0, x1, y1, inclusive) of the `true` pixels of a row-major image `w` wide.
pub fn bounding_box(set: &[bool], w: usize) -> Option<(usize, usize, usize, usize)> {
    let mut b: Option<(usize, usize, usize, usize)> = None;
    for (i, _) in set.iter().enumerate().filter(|(_, m)| **m) {
        let (x, y) = (i % w, i / w);
        b = Some(b.map_or((x, y, x, y), |(x0, y0, x1, y1)| (x0.min(x), y0.min(y), x1.max(x), y1.max(y))));
    }
    b
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distance_of_a_single_point_is_close_to_euclidean() {
        let (w, h) = (21, 21);
        let mut set = vec![false; w * h];
        set[10 * w + 10] = true;
        let d = distance_to(&set, w, h, false);
        assert_eq!(d[10 * w + 10], 0.0);
        assert!((d[10 * w + 20] - 10.0).abs() < 1e-6);
        let diag = d[20 * w + 20];
        assert!((diag - 14.14).abs() < 1.0, "{diag}");
        // Distance to the outside of a full image is "far".
        let inside = distance_to(&vec![true; w * h], w, h, true);
        assert!(inside[0] > 20.0);
    }

    #[test]
    fn parts_are_numbered_and_counted() {
        let set = [true, true, false, true, false, false, true, true];
        let (label, sizes) = parts(&set, 4, 2);
        // Row 0: [x x . x], row 1: [. . x x]: the right column joins the last three.
        assert_eq!(label, vec![1, 1, 0, 2, 0, 0, 2, 2]);
        assert_eq!(sizes, vec![0, 2, 3]);
    }

    #[test]
    fn only_the_seeded_region_is_kept() {
        let (w, h) = (6, 1);
        let label = [true, true, false, true, true, true];
        let out = connected_to(&label, w, h, &[0]);
        assert_eq!(out, vec![true, true, false, false, false, false]);
    }
}
