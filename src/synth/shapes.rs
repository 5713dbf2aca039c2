//! Procedural watertight parts in metres: simulator models that need no file, distractors for
//! clutter, and (later) randomised training objects.
//!
//! Every mesh is closed and consistently wound (counter-clockwise seen from outside, so face
//! normals point out and the signed volume is positive), with shared vertices so that each edge
//! belongs to exactly two faces. Sizes are parameters; [`Part::builtin`] holds realistic defaults
//! (2-10 cm, close to the bench's ISO fasteners and brackets).

use std::f64::consts::TAU;

use nalgebra::Point3;

use crate::cloud::Mesh;

/// Collects vertices/faces in `f64` and converts once at the end (the crate's meshes are `f32`).
#[derive(Default)]
struct Builder {
    v: Vec<[f64; 3]>,
    f: Vec<[u32; 3]>,
}

impl Builder {
    fn vertex(&mut self, x: f64, y: f64, z: f64) -> u32 {
        self.v.push([x, y, z]);
        (self.v.len() - 1) as u32
    }

    /// A ring of 2D points at height `z`; returns the index of its first vertex.
    fn ring(&mut self, pts: &[[f64; 2]], z: f64) -> u32 {
        let first = self.v.len() as u32;
        for p in pts {
            self.vertex(p[0], p[1], z);
        }
        first
    }

    fn tri(&mut self, a: u32, b: u32, c: u32) {
        self.f.push([a, b, c]);
    }

    /// Side wall between two rings of `n` vertices (`lo` below `hi`). With `outward`, a ring that is
    /// counter-clockwise seen from +z gets normals pointing away from its inside (outer walls);
    /// otherwise toward it (the wall of a hole).
    fn wall(&mut self, lo: u32, hi: u32, n: u32, outward: bool) {
        for i in 0..n {
            let j = (i + 1) % n;
            let (a, b, c, d) = (lo + i, lo + j, hi + j, hi + i);
            if outward {
                self.tri(a, b, c);
                self.tri(a, c, d);
            } else {
                self.tri(a, c, b);
                self.tri(a, d, c);
            }
        }
    }

    /// Cap triangles (indices into a ring starting at `base`), flipped for a downward cap.
    fn cap(&mut self, tris: &[[usize; 3]], base: u32, up: bool) {
        for t in tris {
            let [a, b, c] = t.map(|i| base + i as u32);
            if up { self.tri(a, b, c) } else { self.tri(a, c, b) }
        }
    }

    fn finish(self) -> Mesh {
        Mesh {
            vertices: self.v.iter().map(|p| Point3::new(p[0] as f32, p[1] as f32, p[2] as f32)).collect(),
            normals: None,
            faces: self.f,
        }
    }
}

/// Twice the signed area of a 2D polygon (positive when counter-clockwise).
pub fn signed_area2(poly: &[[f64; 2]]) -> f64 {
    let n = poly.len();
    (0..n).map(|i| cross2(poly[i], poly[(i + 1) % n])).sum()
}

fn cross2(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

/// Twice the signed area of triangle abc.
fn orient(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// Triangulates a simple polygon (no self-intersections, no holes; either orientation) by ear
/// clipping. Returns index triples into `poly`, each counter-clockwise (positive area) whatever
/// the input orientation. O(n^2) per clipped ear, fine for CAD profiles of tens to hundreds of
/// vertices. A polygon with fewer than 3 vertices gives no triangles.
pub fn ear_clip(poly: &[[f64; 2]]) -> Vec<[usize; 3]> {
    let n = poly.len();
    if n < 3 {
        return Vec::new();
    }
    // Work on a counter-clockwise index list so that "convex" means positive orientation.
    let mut idx: Vec<usize> = (0..n).collect();
    if signed_area2(poly) < 0.0 {
        idx.reverse();
    }
    let scale = poly.iter().fold(0.0f64, |m, p| m.max(p[0].abs()).max(p[1].abs())).max(f64::MIN_POSITIVE);
    let eps = 1e-12 * scale * scale;
    let mut out = Vec::with_capacity(n - 2);
    while idx.len() > 3 {
        let m = idx.len();
        let is_ear = |k: usize, strict: bool| {
            let (ia, ib, ic) = (idx[(k + m - 1) % m], idx[k], idx[(k + 1) % m]);
            let (a, b, c) = (poly[ia], poly[ib], poly[ic]);
            let o = orient(a, b, c);
            if if strict { o <= eps } else { o < -eps } {
                return false;
            }
            // No other remaining vertex may lie inside or on the candidate triangle (vertices at
            // the same position as a corner, as in touching rings, do not block it).
            idx.iter().all(|&j| {
                if j == ia || j == ib || j == ic {
                    return true;
                }
                let p = poly[j];
                if p == a || p == b || p == c {
                    return true;
                }
                !(orient(a, b, p) >= -eps && orient(b, c, p) >= -eps && orient(c, a, p) >= -eps)
            })
        };
        // Prefer proper ears; a flat (collinear) vertex is clipped only when no proper ear is left,
        // so that the cap still uses every boundary vertex (the side walls share them).
        let k = (0..m).find(|&k| is_ear(k, true)).or_else(|| (0..m).find(|&k| is_ear(k, false)));
        let Some(k) = k else {
            // Not a simple polygon (or numerically degenerate): fan the rest rather than loop.
            for k in 1..m - 1 {
                out.push([idx[0], idx[k], idx[k + 1]]);
            }
            return out;
        };
        out.push([idx[(k + m - 1) % m], idx[k], idx[(k + 1) % m]]);
        idx.remove(k);
    }
    out.push([idx[0], idx[1], idx[2]]);
    out
}

/// Triangulates the region between two nested rings, both counter-clockwise and star-shaped about
/// the inner ring's centre (a nut's hexagon around its hole, a screw head around its shank).
/// Vertices are numbered outer first (0..outer.len()), then inner. The rings are zipped by angle:
/// each inner vertex is joined to the outer vertex nearest in angle, so every boundary edge is used
/// once and the triangles are counter-clockwise as long as every outer vertex sees the inner
/// vertices of its half-sectors (true for a circle well inside a regular polygon).
pub fn ring_cap(outer: &[[f64; 2]], inner: &[[f64; 2]]) -> Vec<[usize; 3]> {
    let (no, ni) = (outer.len(), inner.len());
    if no < 3 || ni < 3 {
        return Vec::new();
    }
    let c = inner.iter().fold([0.0, 0.0], |s, p| [s[0] + p[0] / ni as f64, s[1] + p[1] / ni as f64]);
    let ang = |p: [f64; 2]| (p[1] - c[1]).atan2(p[0] - c[0]);
    let a0 = ang(outer[0]);
    let rel = |p: [f64; 2]| (ang(p) - a0).rem_euclid(TAU);
    // Angles measured from the first outer vertex, increasing along each ring and ending one
    // full turn later; the inner ring starts at its first vertex at or after that angle.
    let mut ao: Vec<f64> = (0..no).map(|k| rel(outer[k])).collect();
    ao[0] = 0.0;
    ao.push(TAU);
    // The inner ring starts at its vertex nearest in angle to the outer start (either side:
    // rounding puts vertices at "the same" angle a hair before or after).
    let signed = |a: f64| if a > std::f64::consts::PI { a - TAU } else { a };
    let si = (0..ni)
        .min_by(|&x, &y| signed(rel(inner[x])).abs().total_cmp(&signed(rel(inner[y])).abs()))
        .unwrap_or(0);
    let mut ai: Vec<f64> = vec![signed(rel(inner[si]))];
    for k in 1..ni {
        let mut a = rel(inner[(si + k) % ni]);
        while a < ai[k - 1] {
            a += TAU;
        }
        ai.push(a);
    }
    ai.push(ai[0] + TAU);
    let pt = |i: usize| if i < no { outer[i] } else { inner[i - no] };
    let (mut a, mut b) = (0usize, 0usize);
    let mut out = Vec::with_capacity(no + ni);
    while a < no || b < ni {
        let (oa, ib) = (a % no, no + (si + b) % ni);
        // Each inner vertex joins the outer vertex nearest in angle: advance the inner ring while
        // its next vertex lies before the angular midpoint of the current outer edge. (Joining to
        // the preceding outer vertex instead can run a diagonal through the hole.) Should that
        // triangle still come out clockwise, the other one is taken.
        let mut inner_step = a == no || (b < ni && ai[b + 1] <= 0.5 * (ao[a] + ao[a + 1]) + 1e-9);
        let outer_tri = [oa, (a + 1) % no, ib];
        let inner_tri = [no + (si + b + 1) % ni, ib, oa];
        let ccw = |t: [usize; 3]| orient(pt(t[0]), pt(t[1]), pt(t[2])) > 0.0;
        if a < no && b < ni && !ccw(if inner_step { inner_tri } else { outer_tri }) {
            inner_step = !inner_step;
        }
        if !inner_step {
            out.push(outer_tri);
            a += 1;
        } else {
            out.push(inner_tri);
            b += 1;
        }
    }
    out
}

/// Axis-aligned box centred at the origin with the given full extents.
pub fn box_mesh(size: [f64; 3]) -> Mesh {
    let [hx, hy, hz] = size.map(|s| s / 2.0);
    let rect = [[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]];
    prism(&rect, -hz, hz)
}

/// Regular `segments`-gon approximating a circle, counter-clockwise, first vertex on +x.
pub fn circle(radius: f64, segments: usize) -> Vec<[f64; 2]> {
    (0..segments)
        .map(|i| {
            let t = TAU * i as f64 / segments as f64;
            [radius * t.cos(), radius * t.sin()]
        })
        .collect()
}

/// Regular hexagon with the given width across flats, counter-clockwise, a corner on +x.
pub fn hexagon(across_flats: f64) -> Vec<[f64; 2]> {
    circle(across_flats / 3f64.sqrt(), 6)
}

/// Cylinder about z, centred at the origin; caps are fans about their centres.
pub fn cylinder(radius: f64, height: f64, segments: usize) -> Mesh {
    let n = segments.max(3) as u32;
    let ring = circle(radius, n as usize);
    let mut b = Builder::default();
    let lo = b.ring(&ring, -height / 2.0);
    let hi = b.ring(&ring, height / 2.0);
    b.wall(lo, hi, n, true);
    let (cl, ch) = (b.vertex(0.0, 0.0, -height / 2.0), b.vertex(0.0, 0.0, height / 2.0));
    for i in 0..n {
        let j = (i + 1) % n;
        b.tri(ch, hi + i, hi + j);
        b.tri(cl, lo + j, lo + i);
    }
    b.finish()
}

/// Extrusion of a simple polygon (any orientation, convex or not) from `z0` to `z1` along z.
/// The caps are ear-clipped.
pub fn prism(polygon: &[[f64; 2]], z0: f64, z1: f64) -> Mesh {
    let mut poly = polygon.to_vec();
    if signed_area2(&poly) < 0.0 {
        poly.reverse();
    }
    let n = poly.len() as u32;
    let tris = ear_clip(&poly);
    let mut b = Builder::default();
    let lo = b.ring(&poly, z0);
    let hi = b.ring(&poly, z1);
    b.wall(lo, hi, n, true);
    b.cap(&tris, hi, true);
    b.cap(&tris, lo, false);
    b.finish()
}

/// Extrusion of the region between an outer polygon and a hole (see [`ring_cap`] for the shapes
/// it accepts) from `z0` to `z1`.
pub fn prism_with_hole(outer: &[[f64; 2]], hole: &[[f64; 2]], z0: f64, z1: f64) -> Mesh {
    let ccw = |p: &[[f64; 2]]| {
        let mut p = p.to_vec();
        if signed_area2(&p) < 0.0 {
            p.reverse();
        }
        p
    };
    let (outer, hole) = (ccw(outer), ccw(hole));
    let (no, ni) = (outer.len() as u32, hole.len() as u32);
    let tris = ring_cap(&outer, &hole);
    let mut b = Builder::default();
    let (ol, il) = (b.ring(&outer, z0), b.ring(&hole, z0));
    let (oh, ih) = (b.ring(&outer, z1), b.ring(&hole, z1));
    debug_assert_eq!(il, ol + no);
    debug_assert_eq!(ih, oh + no);
    b.wall(ol, oh, no, true);
    b.wall(il, ih, ni, false);
    b.cap(&tris, oh, true);
    b.cap(&tris, ol, false);
    b.finish()
}

/// L-shaped profile (legs `leg_a` along x and `leg_b` along y, plate `thickness`, a 45-degree
/// chamfer of `chamfer` in the inner corner) extruded by `width` along z, centred on z = 0.
/// Unequal legs make it asymmetric (one symmetry); equal legs give a 2-fold axis.
pub fn l_bracket(leg_a: f64, leg_b: f64, thickness: f64, width: f64, chamfer: f64) -> Mesh {
    let (t, c) = (thickness, chamfer.clamp(0.0, (leg_a.min(leg_b) - thickness) * 0.9));
    let mut profile = vec![[0.0, 0.0], [leg_a, 0.0], [leg_a, t]];
    if c > 0.0 {
        profile.extend([[t + c, t], [t, t + c]]);
    } else {
        profile.push([t, t]);
    }
    profile.extend([[t, leg_b], [0.0, leg_b]]);
    prism(&profile, -width / 2.0, width / 2.0)
}

/// T-shaped profile (a flange `flange_w` x `flange_t` on top of a stem `stem_h` x `stem_t`)
/// extruded by `width`: a concave part with exactly one 2-fold symmetry axis (the stem's).
pub fn tee(flange_w: f64, flange_t: f64, stem_h: f64, stem_t: f64, width: f64) -> Mesh {
    let (fw, st) = (flange_w / 2.0, stem_t / 2.0);
    let top = stem_h + flange_t;
    let profile = [
        [-st, 0.0],
        [st, 0.0],
        [st, stem_h],
        [fw, stem_h],
        [fw, top],
        [-fw, top],
        [-fw, stem_h],
        [-st, stem_h],
    ];
    prism(&profile, -width / 2.0, width / 2.0)
}

/// Hex nut: a hexagonal prism (`across_flats`, `thickness`) with a round hole of `hole_diameter`
/// (`hole_segments`, rounded to a multiple of 6 so the hole keeps the hexagon's symmetry).
pub fn hex_nut(across_flats: f64, hole_diameter: f64, thickness: f64, hole_segments: usize) -> Mesh {
    let segs = hole_segments.max(6).div_ceil(6) * 6;
    prism_with_hole(
        &hexagon(across_flats),
        &circle(hole_diameter / 2.0, segs),
        -thickness / 2.0,
        thickness / 2.0,
    )
}

/// Hex-head screw along z: a round shank (`shank_diameter` x `length`, from z = 0 up) under a
/// hexagonal head (`across_flats` x `head_height`). The head's underside is a ring joining the
/// hexagon to the shank, so the solid is one closed surface. Symmetry: 6-fold about z, no flips.
pub fn hex_screw(
    across_flats: f64,
    head_height: f64,
    shank_diameter: f64,
    length: f64,
    segments: usize,
) -> Mesh {
    let segs = segments.max(6).div_ceil(6) * 6;
    let hex = hexagon(across_flats);
    let shank = circle(shank_diameter / 2.0, segs);
    let (nh, ns) = (hex.len() as u32, shank.len() as u32);
    let mut b = Builder::default();
    let s_lo = b.ring(&shank, 0.0);
    let s_hi = b.ring(&shank, length);
    b.wall(s_lo, s_hi, ns, true);
    let c = b.vertex(0.0, 0.0, 0.0);
    for i in 0..ns {
        b.tri(c, s_lo + (i + 1) % ns, s_lo + i);
    }
    let h_lo = b.ring(&hex, length);
    let h_hi = b.ring(&hex, length + head_height);
    b.wall(h_lo, h_hi, nh, true);
    b.cap(&ear_clip(&hex), h_hi, true);
    // Underside ring: outer = hexagon at h_lo, inner = the shank's top ring (shared vertices).
    for t in ring_cap(&hex, &shank) {
        let [a, bb, cc] =
            t.map(|i| if i < hex.len() { h_lo + i as u32 } else { s_hi + (i - hex.len()) as u32 });
        b.tri(a, cc, bb);
    }
    b.finish()
}

/// A spur gear in the xy-plane, `thickness` along z (centred), with a round bore: `teeth` teeth
/// of module `module` (pitch radius m z / 2, tip radius + m, root radius - 1.25 m), each a
/// trapezoid half a pitch wide at the root and a quarter at the tip. Symmetry: `teeth`-fold about
/// z and the flips about the axes through a tooth and through a gap. The family of the dev set's
/// gear, in other sizes and tooth counts (its near misses).
pub fn spur_gear(module: f64, teeth: usize, thickness: f64, bore_diameter: f64) -> Mesh {
    gap_gear(module, teeth, 0, thickness, bore_diameter)
}

/// The outline of [`spur_gear`]: four vertices a tooth, counter-clockwise.
pub fn gear_outline(module: f64, teeth: usize) -> Vec<[f64; 2]> {
    gear_outline_with_gap(module, teeth, 0)
}

/// A spur gear with its first `gap` teeth cut back to the root circle (a mutilated gear, as
/// in intermittent drives). Turned by a whole number of pitches it looks almost, but not
/// exactly, the same: a part with near-symmetries (`crate::geometry::near_symmetry`) whose
/// turns a pose must tell apart, which the calibration's fit sets need (issue 18).
pub fn gap_gear(module: f64, teeth: usize, gap: usize, thickness: f64, bore_diameter: f64) -> Mesh {
    let z = teeth.max(6);
    // Bore segments a multiple of the tooth count, so the solid keeps the teeth's symmetry.
    let segs = z * 48usize.div_ceil(z);
    let outline = gear_outline_with_gap(module, z, gap.min(z - 1));
    prism_with_hole(&outline, &circle(bore_diameter / 2.0, segs), -thickness / 2.0, thickness / 2.0)
}

/// A flat ring whose rim has one notch `notch_deg` wide and `notch_depth` deep (a locating
/// notch): nearly round about its axis, like [`gap_gear`].
pub fn notched_washer(
    outer_diameter: f64,
    hole_diameter: f64,
    thickness: f64,
    notch_deg: f64,
    notch_depth: f64,
    segments: usize,
) -> Mesh {
    let segs = segments.max(12);
    let (r, half) = (outer_diameter / 2.0, notch_deg.to_radians() / 2.0);
    let outline: Vec<[f64; 2]> = (0..segs)
        .map(|i| {
            let t = TAU * i as f64 / segs as f64;
            let signed = if t > std::f64::consts::PI { t - TAU } else { t };
            let radius = if signed.abs() <= half + 1e-9 { r - notch_depth } else { r };
            [radius * t.cos(), radius * t.sin()]
        })
        .collect();
    prism_with_hole(&outline, &circle(hole_diameter / 2.0, segs), -thickness / 2.0, thickness / 2.0)
}

/// [`gear_outline`] with the first `gap` teeth on the root circle (same vertex count).
fn gear_outline_with_gap(module: f64, teeth: usize, gap: usize) -> Vec<[f64; 2]> {
    let z = teeth.max(6);
    let r = module * z as f64 / 2.0;
    let (ra, rf) = (r + module, r - 1.25 * module);
    let pitch = TAU / z as f64;
    let at = |radius: f64, a: f64| [radius * a.cos(), radius * a.sin()];
    let mut outline = Vec::with_capacity(4 * z);
    for k in 0..z {
        let a = k as f64 * pitch;
        let tip = if k < gap { rf } else { ra };
        outline.extend([
            at(rf, a - 0.25 * pitch),
            at(tip, a - 0.125 * pitch),
            at(tip, a + 0.125 * pitch),
            at(rf, a + 0.25 * pitch),
        ]);
    }
    outline
}

/// A named part with its parameters: what `builtin:NAME` resolves to, and the handle training
/// data generators vary.
#[derive(Debug, Clone, PartialEq)]
pub enum Part {
    Box {
        size: [f64; 3],
    },
    Cylinder {
        radius: f64,
        height: f64,
        segments: usize,
    },
    Bracket {
        leg_a: f64,
        leg_b: f64,
        thickness: f64,
        width: f64,
        chamfer: f64,
    },
    Tee {
        flange_w: f64,
        flange_t: f64,
        stem_h: f64,
        stem_t: f64,
        width: f64,
    },
    HexPrism {
        across_flats: f64,
        thickness: f64,
    },
    Nut {
        across_flats: f64,
        hole_diameter: f64,
        thickness: f64,
        hole_segments: usize,
    },
    Screw {
        across_flats: f64,
        head_height: f64,
        shank_diameter: f64,
        length: f64,
        segments: usize,
    },
    Gear {
        module: f64,
        teeth: usize,
        thickness: f64,
        bore_diameter: f64,
    },
    /// [`gap_gear`]: a spur gear with `gap` teeth cut away.
    GapGear {
        module: f64,
        teeth: usize,
        gap: usize,
        thickness: f64,
        bore_diameter: f64,
    },
    /// [`notched_washer`]: a washer with a locating notch in its rim.
    NotchedWasher {
        outer_diameter: f64,
        hole_diameter: f64,
        thickness: f64,
        notch_deg: f64,
        notch_depth: f64,
        segments: usize,
    },
    /// A flat ring (a round outline of `segments` sides).
    Washer {
        outer_diameter: f64,
        hole_diameter: f64,
        thickness: f64,
        segments: usize,
    },
}

/// Names accepted by [`Part::builtin`]. After the seven basic parts come near misses of one
/// another and of the dev set's parts (same family, another size or tooth count), for mixed-bin
/// sets, then nearly round parts (near-symmetries, for the calibration's fit sets): none of
/// them is a bench part.
pub const BUILTIN_NAMES: [&str; 19] = [
    "bracket",
    "nut",
    "screw",
    "box",
    "cylinder",
    "hex_prism",
    "tee",
    "gear",
    "gear_z12",
    "gear_z20",
    "gear_small",
    "nut_m12",
    "nut_m20",
    "screw_m10x30",
    "screw_m8x40",
    "washer",
    "gear_z12_gap",
    "gear_z24_gap2",
    "notched_washer",
];

impl Part {
    /// Default part for a name (`"nut"` or `"builtin:nut"`), in metres:
    /// bracket 40 x 30 mm legs, 4 mm plate, 20 mm wide; nut M16 (24 mm across flats, 14.8 mm);
    /// screw M10x40 (16 mm hex head 6.4 mm high); box 50 x 30 x 20 mm; cylinder 24 x 50 mm;
    /// hex prism 24 x 12 mm; tee 40 x 30 mm, 5 mm plates, 20 mm wide.
    pub fn builtin(name: &str) -> Option<Part> {
        let name = name.strip_prefix("builtin:").unwrap_or(name);
        Some(match name {
            "bracket" | "l_bracket" => {
                Part::Bracket { leg_a: 0.040, leg_b: 0.030, thickness: 0.004, width: 0.020, chamfer: 0.003 }
            }
            "nut" | "hex_nut" => {
                Part::Nut { across_flats: 0.024, hole_diameter: 0.016, thickness: 0.0148, hole_segments: 48 }
            }
            "screw" | "hex_screw" => Part::Screw {
                across_flats: 0.016,
                head_height: 0.0064,
                shank_diameter: 0.010,
                length: 0.040,
                segments: 36,
            },
            "box" => Part::Box { size: [0.050, 0.030, 0.020] },
            "cylinder" => Part::Cylinder { radius: 0.012, height: 0.050, segments: 64 },
            "hex_prism" => Part::HexPrism { across_flats: 0.024, thickness: 0.012 },
            "tee" => {
                Part::Tee { flange_w: 0.040, flange_t: 0.005, stem_h: 0.025, stem_t: 0.005, width: 0.020 }
            }
            // Gears of module 2.5 mm, 10 mm thick: 16 teeth (45 mm tip diameter), 12, 20; and a
            // 16-tooth gear of module 2 mm (36 mm).
            "gear" => Part::Gear { module: 0.0025, teeth: 16, thickness: 0.010, bore_diameter: 0.010 },
            "gear_z12" => Part::Gear { module: 0.0025, teeth: 12, thickness: 0.010, bore_diameter: 0.010 },
            "gear_z20" => Part::Gear { module: 0.0025, teeth: 20, thickness: 0.010, bore_diameter: 0.010 },
            "gear_small" => Part::Gear { module: 0.002, teeth: 16, thickness: 0.008, bore_diameter: 0.008 },
            // ISO 4032 nuts M12 (18 mm across flats, 10.8 mm) and M20 (30 mm, 18 mm).
            "nut_m12" => {
                Part::Nut { across_flats: 0.018, hole_diameter: 0.012, thickness: 0.0108, hole_segments: 48 }
            }
            "nut_m20" => {
                Part::Nut { across_flats: 0.030, hole_diameter: 0.020, thickness: 0.018, hole_segments: 48 }
            }
            "screw_m10x30" => Part::Screw {
                across_flats: 0.016,
                head_height: 0.0064,
                shank_diameter: 0.010,
                length: 0.030,
                segments: 36,
            },
            "screw_m8x40" => Part::Screw {
                across_flats: 0.013,
                head_height: 0.0053,
                shank_diameter: 0.008,
                length: 0.040,
                segments: 36,
            },
            // A flat washer, 30 mm outside, 17 mm hole, 3 mm thick.
            "washer" => {
                Part::Washer { outer_diameter: 0.030, hole_diameter: 0.017, thickness: 0.003, segments: 48 }
            }
            // Gears with teeth cut away: 12 teeth of module 2.5 mm less one; 24 of module 2 mm
            // less two (48 mm).
            "gear_z12_gap" => {
                Part::GapGear { module: 0.0025, teeth: 12, gap: 1, thickness: 0.010, bore_diameter: 0.010 }
            }
            "gear_z24_gap2" => {
                Part::GapGear { module: 0.002, teeth: 24, gap: 2, thickness: 0.008, bore_diameter: 0.012 }
            }
            // A 36 mm washer, 12 mm hole, 5 mm thick, with a 30-degree notch 4 mm deep.
            "notched_washer" => Part::NotchedWasher {
                outer_diameter: 0.036,
                hole_diameter: 0.012,
                thickness: 0.005,
                notch_deg: 30.0,
                notch_depth: 0.004,
                segments: 48,
            },
            _ => return None,
        })
    }

    pub fn mesh(&self) -> Mesh {
        match *self {
            Part::Box { size } => box_mesh(size),
            Part::Cylinder { radius, height, segments } => cylinder(radius, height, segments),
            Part::Bracket { leg_a, leg_b, thickness, width, chamfer } => {
                l_bracket(leg_a, leg_b, thickness, width, chamfer)
            }
            Part::Tee { flange_w, flange_t, stem_h, stem_t, width } => {
                tee(flange_w, flange_t, stem_h, stem_t, width)
            }
            Part::HexPrism { across_flats, thickness } => {
                prism(&hexagon(across_flats), -thickness / 2.0, thickness / 2.0)
            }
            Part::Washer { outer_diameter, hole_diameter, thickness, segments } => {
                let segs = segments.max(6);
                let (outer, hole) = (circle(outer_diameter / 2.0, segs), circle(hole_diameter / 2.0, segs));
                prism_with_hole(&outer, &hole, -thickness / 2.0, thickness / 2.0)
            }
            Part::Nut { across_flats, hole_diameter, thickness, hole_segments } => {
                hex_nut(across_flats, hole_diameter, thickness, hole_segments)
            }
            Part::Screw { across_flats, head_height, shank_diameter, length, segments } => {
                hex_screw(across_flats, head_height, shank_diameter, length, segments)
            }
            Part::Gear { module, teeth, thickness, bore_diameter } => {
                spur_gear(module, teeth, thickness, bore_diameter)
            }
            Part::GapGear { module, teeth, gap, thickness, bore_diameter } => {
                gap_gear(module, teeth, gap, thickness, bore_diameter)
            }
            Part::NotchedWasher {
                outer_diameter,
                hole_diameter,
                thickness,
                notch_deg,
                notch_depth,
                segments,
            } => notched_washer(outer_diameter, hole_diameter, thickness, notch_deg, notch_depth, segments),
        }
    }
}

/// The mesh of a built-in part (`"builtin:nut"` or `"nut"`), `None` for an unknown name.
pub fn builtin(name: &str) -> Option<Mesh> {
    Part::builtin(name).map(|p| p.mesh())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::symmetry::{is_watertight, mass_properties};
    use crate::synth::placement::contains;

    fn poly_area(p: &[[f64; 2]]) -> f64 {
        signed_area2(p).abs() / 2.0
    }

    /// Even-odd point-in-polygon test.
    fn inside(poly: &[[f64; 2]], q: [f64; 2]) -> bool {
        let n = poly.len();
        let mut c = false;
        for i in 0..n {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            if (a[1] > q[1]) != (b[1] > q[1]) && q[0] < a[0] + (q[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1]) {
                c = !c;
            }
        }
        c
    }

    fn check_triangulation(poly: &[[f64; 2]]) {
        let tris = ear_clip(poly);
        assert_eq!(tris.len(), poly.len() - 2);
        let mut total = 0.0;
        for t in &tris {
            let (a, b, c) = (poly[t[0]], poly[t[1]], poly[t[2]]);
            let o = orient(a, b, c);
            assert!(o > 0.0, "triangle {t:?} not counter-clockwise ({o})");
            total += o / 2.0;
            let centroid = [(a[0] + b[0] + c[0]) / 3.0, (a[1] + b[1] + c[1]) / 3.0];
            assert!(inside(poly, centroid), "triangle {t:?} outside the polygon");
        }
        assert!((total - poly_area(poly)).abs() < 1e-12 * poly_area(poly).max(1.0), "{total}");
    }

    #[test]
    fn ear_clipping_of_concave_polygons() {
        let l = vec![[0.0, 0.0], [4.0, 0.0], [4.0, 1.0], [1.0, 1.0], [1.0, 3.0], [0.0, 3.0]];
        check_triangulation(&l);
        let mut cw = l.clone();
        cw.reverse();
        check_triangulation(&cw);
        // A comb with deep notches: many reflex vertices.
        let mut comb = vec![[0.0, 0.0], [7.0, 0.0]];
        for t in (0..4).rev() {
            let x = 2.0 * t as f64;
            comb.extend([[x + 1.0, 3.0], [x, 3.0]]);
            if t > 0 {
                comb.extend([[x, 1.0], [x - 1.0, 1.0]]);
            }
        }
        check_triangulation(&comb);
        // A star (alternating radii) and a U shape.
        let star: Vec<[f64; 2]> = (0..14)
            .map(|i| {
                let r = if i % 2 == 0 { 1.0 } else { 0.35 };
                let t = TAU * i as f64 / 14.0;
                [r * t.cos(), r * t.sin()]
            })
            .collect();
        check_triangulation(&star);
        let u = vec![
            [0.0, 0.0],
            [3.0, 0.0],
            [3.0, 3.0],
            [2.0, 3.0],
            [2.0, 1.0],
            [1.0, 1.0],
            [1.0, 3.0],
            [0.0, 3.0],
        ];
        check_triangulation(&u);
    }

    #[test]
    fn ring_cap_covers_the_annulus() {
        let outer = hexagon(2.0);
        for (r, segs) in [(0.6, 6usize), (0.6, 12), (0.6, 48), (0.6, 50), (0.9, 48), (0.95, 36)] {
            let hole = circle(r, segs);
            let tris = ring_cap(&outer, &hole);
            let all: Vec<[f64; 2]> = outer.iter().chain(&hole).copied().collect();
            assert_eq!(tris.len(), outer.len() + hole.len());
            let mut total = 0.0;
            for t in &tris {
                let o = orient(all[t[0]], all[t[1]], all[t[2]]);
                assert!(o > 0.0, "segs {segs}: {t:?} {o}");
                total += o / 2.0;
                // Sample points of the triangle lie in the annulus (no diagonal cuts the hole).
                for w in [[1.0, 1.0, 1.0], [4.0, 1.0, 1.0], [1.0, 4.0, 1.0], [1.0, 1.0, 4.0]] {
                    let s = w[0] + w[1] + w[2];
                    let p = [0, 1].map(|k| (0..3).map(|i| w[i] * all[t[i]][k]).sum::<f64>() / s);
                    assert!(
                        inside(&outer, p) && !inside(&hole, p),
                        "segs {segs} r {r}: {t:?} leaves the ring"
                    );
                }
            }
            let want = poly_area(&outer) - poly_area(&hole);
            assert!((total - want).abs() < 1e-12, "segs {segs}: {total} vs {want}");
        }
    }

    /// Closed, outward, and the volume it encloses.
    fn check_solid(m: &Mesh, volume: f64, name: &str) {
        assert!(is_watertight(m), "{name} not watertight");
        let mp = mass_properties(m);
        assert!((mp.volume - volume).abs() < 1e-5 * volume, "{name}: volume {} vs {volume}", mp.volume);
        // Outward normals: a point just outside each face (along its normal) is outside the solid,
        // checked by ray parity against all faces.
        for f in 0..m.faces.len() {
            let [a, b, c] = m.triangle(f);
            let centre = Point3::from((a.coords + b.coords + c.coords) / 3.0).cast::<f64>();
            let n = m.face_normal(f).cast::<f64>();
            let out = centre + n * 1e-5;
            let inn = centre - n * 1e-5;
            assert!(n.norm() > 0.5, "{name}: face {f} is degenerate");
            assert!(!contains(m, &out), "{name}: face {f} normal points inward {:?}", m.triangle(f));
            assert!(contains(m, &inn), "{name}: face {f} has no inside behind it");
        }
    }

    fn ngon_area(r: f64, n: usize) -> f64 {
        0.5 * n as f64 * r * r * (TAU / n as f64).sin()
    }

    #[test]
    fn primitives_are_closed_outward_solids() {
        check_solid(&box_mesh([0.05, 0.03, 0.02]), 0.05 * 0.03 * 0.02, "box");
        check_solid(&cylinder(0.012, 0.05, 64), ngon_area(0.012, 64) * 0.05, "cylinder");
        let hex_area = poly_area(&hexagon(0.024));
        assert!((hex_area - 3f64.sqrt() / 2.0 * 0.024f64.powi(2)).abs() < 1e-12);
        check_solid(&prism(&hexagon(0.024), 0.0, 0.012), hex_area * 0.012, "hex prism");
        check_solid(&hex_nut(0.024, 0.016, 0.0148, 48), (hex_area - ngon_area(0.008, 48)) * 0.0148, "nut");
        check_solid(
            &hex_screw(0.016, 0.0064, 0.010, 0.040, 36),
            poly_area(&hexagon(0.016)) * 0.0064 + ngon_area(0.005, 36) * 0.040,
            "screw",
        );
        let (a, b, t, w, c) = (0.04, 0.03, 0.004, 0.02, 0.003);
        let l_area = a * t + (b - t) * t + c * c / 2.0;
        check_solid(&l_bracket(a, b, t, w, c), l_area * w, "bracket");
        check_solid(&tee(0.04, 0.005, 0.025, 0.005, 0.02), (0.04 * 0.005 + 0.025 * 0.005) * 0.02, "tee");
        let gear_area = poly_area(&gear_outline(0.0025, 16)) - ngon_area(0.005, 48);
        check_solid(&spur_gear(0.0025, 16, 0.010, 0.010), gear_area * 0.010, "gear");
    }

    /// The nearly round builtins are what they are for: turns that look almost the same and
    /// are not symmetries; the full gear they are cut from has none (its turns are exact).
    #[test]
    fn nearly_round_builtins_have_near_symmetries() {
        use crate::model::{PrepareParams, PreparedModel};
        for (name, near) in
            [("gear_z12_gap", true), ("gear_z24_gap2", true), ("notched_washer", true), ("gear_z12", false)]
        {
            let model = PreparedModel::prepare(&builtin(name).unwrap(), &PrepareParams::default()).unwrap();
            assert_eq!(
                !model.near_symmetries.is_empty(),
                near,
                "{name}: {} near-symmetries",
                model.near_symmetries.len()
            );
        }
    }

    #[test]
    fn builtins_resolve_with_realistic_sizes() {
        for name in BUILTIN_NAMES {
            let m = builtin(&format!("builtin:{name}")).unwrap();
            assert!(is_watertight(&m), "{name}");
            let (lo, hi) = crate::geometry::sampling::bounds(&m.vertices);
            let ext = hi - lo;
            let largest = ext.x.max(ext.y).max(ext.z);
            assert!((0.02..=0.1).contains(&largest), "{name}: largest extent {largest}");
        }
        assert!(builtin("builtin:teapot").is_none());
        assert_eq!(Part::builtin("nut"), Part::builtin("builtin:nut"));
    }
}
