//! The part of the vector registration passes that is the same at every width: each lane's
//! depth ray carried into the RGB camera and through its lens (rotation, translation,
//! perspective division, Brown–Conrady distortion), in `Registration::project`'s order of
//! operations, so every width gives the portable path's floats bit for bit.

use super::Registration;

/// A registration's pose and RGB intrinsics, each splatted into a vector of the pass's width.
#[derive(Clone, Copy)]
pub(super) struct LensConstants<V> {
    r: [V; 9],
    t: [V; 3],
    /// Intrinsics in 1/256 pixel.
    fx256: V,
    fy256: V,
    cx256: V,
    cy256: V,
    k1: V,
    k2: V,
    k3: V,
    p1: V,
    p2: V,
    /// 2·p1 and 2·p2 (exact).
    two_p1: V,
    two_p2: V,
    one: V,
}

impl<V: Copy> LensConstants<V> {
    /// `reg`'s values, each made a vector by `splat` (the width's `set1`).
    #[inline(always)]
    pub(super) fn new(reg: &Registration, splat: impl Fn(f32) -> V) -> LensConstants<V> {
        LensConstants {
            r: reg.r.map(&splat),
            t: reg.t.map(&splat),
            fx256: splat(reg.fx * 256.0),
            fy256: splat(reg.fy * 256.0),
            cx256: splat(reg.cx * 256.0),
            cy256: splat(reg.cy * 256.0),
            k1: splat(reg.k1),
            k2: splat(reg.k2),
            k3: splat(reg.k3),
            p1: splat(reg.p1),
            p2: splat(reg.p2),
            two_p1: splat(2.0 * reg.p1),
            two_p2: splat(2.0 * reg.p2),
            one: splat(1.0),
        }
    }
}

/// The vector float arithmetic of one width: its add, multiply and divide intrinsics.
pub(super) struct FloatOps<A, M, D> {
    pub add: A,
    pub mul: M,
    pub div: D,
}

/// Lanes of depth rays (`x`, `y` at depth `z`) in the RGB camera: the depth along its axis
/// and the distorted pixel coordinates in 1/256 pixel, before rounding. Always inlined, so
/// inside a pass compiled for its width each closure of `ops` is the one instruction.
#[inline(always)]
pub(super) fn project_lanes<V: Copy, A, M, D>(
    c: &LensConstants<V>,
    ops: &FloatOps<A, M, D>,
    x: V,
    y: V,
    z: V,
) -> (V, V, V)
where
    A: Fn(V, V) -> V,
    M: Fn(V, V) -> V,
    D: Fn(V, V) -> V,
{
    let (add, mul) = (&ops.add, &ops.mul);
    let r = &c.r;
    let row = |a: V, b: V, d: V, t: V| add(mul(z, add(add(mul(a, x), mul(b, y)), d)), t);
    let qx = row(r[0], r[1], r[2], c.t[0]);
    let qy = row(r[3], r[4], r[5], c.t[1]);
    let qz = row(r[6], r[7], r[8], c.t[2]);
    let inv = (ops.div)(c.one, qz);
    let xn = mul(qx, inv);
    let yn = mul(qy, inv);
    let r2 = add(mul(xn, xn), mul(yn, yn));
    let radial = add(c.one, mul(r2, add(c.k1, mul(r2, add(c.k2, mul(r2, c.k3))))));
    let s = add(add(radial, mul(c.two_p1, yn)), mul(c.two_p2, xn));
    let xd = add(mul(xn, s), mul(c.p2, r2));
    let yd = add(mul(yn, s), mul(c.p1, r2));
    (
        qz,
        add(mul(c.fx256, xd), c.cx256),
        add(mul(c.fy256, yd), c.cy256),
    )
}
