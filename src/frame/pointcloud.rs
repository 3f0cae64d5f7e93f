//! Point clouds in the depth camera frame: organized (one point per depth pixel, invalid
//! points NaN) and dense (valid points only). Each point is 16 bytes, x y z `f32` in metres
//! then r g b a, the layout Foxglove's `PointCloud` and PCL's `PointXYZRGBA` use, so clouds are
//! published without conversion.

/// Colour of a depth pixel: RGB plus alpha 255, or all zero where the RGB camera does not see it.
pub type Rgba = [u8; 4];

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct PointXyzRgba {
    pub x: f32,
    pub y: f32,
    pub z: f32,
    /// Colour; alpha 0 means the RGB camera did not see this point.
    pub rgba: Rgba,
}

impl PointXyzRgba {
    pub const INVALID: PointXyzRgba = PointXyzRgba {
        x: f32::NAN,
        y: f32::NAN,
        z: f32::NAN,
        rgba: [0; 4],
    };

    pub fn is_valid(&self) -> bool {
        self.z.is_finite()
    }
}

// The wire layout below relies on it: three f32 and four bytes, no padding.
const _: () = assert!(std::mem::size_of::<PointXyzRgba>() == 16);

impl PointXyzRgba {
    /// The point as `foxglove.PointCloud` packs it: x, y, z as little-endian f32, then rgba.
    pub fn wire_bytes(&self) -> [u8; 16] {
        let mut b = [0u8; 16];
        b[0..4].copy_from_slice(&self.x.to_le_bytes());
        b[4..8].copy_from_slice(&self.y.to_le_bytes());
        b[8..12].copy_from_slice(&self.z.to_le_bytes());
        b[12..16].copy_from_slice(&self.rgba);
        b
    }
}

/// The memory of `points` as bytes: on a little-endian CPU, their wire bytes.
fn memory_of(points: &[PointXyzRgba]) -> &[u8] {
    // SAFETY: PointXyzRgba is repr(C): three f32 and a [u8; 4], 16 bytes with no padding
    // (asserted above), so every byte of the slice's memory is initialized, and u8 has no
    // alignment to meet. The byte slice covers exactly the points' memory and lives no
    // longer than the borrow of `points`.
    unsafe {
        std::slice::from_raw_parts(points.as_ptr().cast::<u8>(), std::mem::size_of_val(points))
    }
}

/// Appends the points' wire bytes ([`PointXyzRgba::wire_bytes`]) to `out`.
pub fn append_wire_bytes(points: &[PointXyzRgba], out: &mut Vec<u8>) {
    if cfg!(target_endian = "little") {
        out.extend_from_slice(memory_of(points));
    } else {
        for p in points {
            out.extend_from_slice(&p.wire_bytes());
        }
    }
}

/// The runs of consecutive valid points in `points`, in order (each copied whole where
/// points are copied).
pub fn valid_runs(points: &[PointXyzRgba]) -> impl Iterator<Item = &[PointXyzRgba]> {
    points
        .split(|p| !p.is_valid())
        .filter(|run| !run.is_empty())
}

/// The valid points of a cloud, in pixel order, kept in their wire layout (little-endian
/// x y z `f32`, then r g b a): the `data` of a `foxglove.PointCloud` as it is sent. The
/// registration pass writes it directly, so the points channel sends these bytes without
/// encoding or copying them.
#[derive(Clone, Debug, Default)]
pub struct WireCloud {
    /// Room for the points, each with its fields already in wire byte order (a no-op on
    /// little-endian CPUs), so the memory of the first `len` is the wire bytes. Initialized
    /// once, at its largest, so that filling it costs only the points written.
    buffer: Vec<PointXyzRgba>,
    len: usize,
}

/// A point with its fields in wire byte order.
#[inline(always)]
fn to_wire(p: PointXyzRgba) -> PointXyzRgba {
    let le = |v: f32| f32::from_bits(v.to_bits().to_le());
    PointXyzRgba {
        x: le(p.x),
        y: le(p.y),
        z: le(p.z),
        rgba: p.rgba,
    }
}

impl WireCloud {
    /// An empty cloud with room for `capacity` points (filled frame after frame without
    /// growing).
    pub fn with_capacity(capacity: usize) -> WireCloud {
        WireCloud {
            buffer: vec![PointXyzRgba::INVALID; capacity],
            len: 0,
        }
    }

    /// Replaces the contents with up to `max` points that `fill` writes in order, through
    /// the writer it is given.
    #[inline(always)]
    pub fn fill_with(&mut self, max: usize, fill: impl FnOnce(&mut WirePoints<'_>)) {
        if self.buffer.len() < max {
            self.buffer.resize(max, PointXyzRgba::INVALID);
        }
        let mut writer = WirePoints {
            room: &mut self.buffer[..max],
            len: 0,
        };
        fill(&mut writer);
        self.len = writer.len;
    }

    /// Replaces the contents with the valid points of `cloud`.
    pub fn fill_from(&mut self, cloud: &PointCloud) {
        self.fill_with(cloud.points.len(), |out| {
            for run in valid_runs(&cloud.points) {
                out.extend(run);
            }
        });
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// How many points have a colour (alpha 255).
    pub fn coloured_count(&self) -> usize {
        self.buffer[..self.len]
            .iter()
            .filter(|p| p.rgba[3] == 255)
            .count()
    }

    /// The points as this CPU reads them.
    pub fn points(&self) -> impl Iterator<Item = PointXyzRgba> + '_ {
        // Converting from wire order is the same swap as converting to it.
        self.buffer[..self.len].iter().map(|p| to_wire(*p))
    }

    /// The wire bytes, 16 per point.
    pub fn as_bytes(&self) -> &[u8] {
        // The points are kept in wire byte order, so their memory is the wire bytes.
        memory_of(&self.buffer[..self.len])
    }
}

impl PartialEq for WireCloud {
    fn eq(&self, other: &WireCloud) -> bool {
        self.as_bytes() == other.as_bytes()
    }
}

/// Writes the points of a [`WireCloud`] being filled.
pub struct WirePoints<'a> {
    room: &'a mut [PointXyzRgba],
    len: usize,
}

impl WirePoints<'_> {
    /// Appends valid points, copied whole on little-endian CPUs (where the wire order is
    /// the CPU's); points past the room asked for are not kept.
    pub fn extend(&mut self, points: &[PointXyzRgba]) {
        let room = &mut self.room[self.len..];
        let n = points.len().min(room.len());
        if cfg!(target_endian = "little") {
            room[..n].copy_from_slice(&points[..n]);
        } else {
            for (slot, p) in room.iter_mut().zip(&points[..n]) {
                *slot = to_wire(*p);
            }
        }
        self.len += n;
    }

    /// Appends a valid point; a point past the room asked for is not kept (the filling
    /// pass writes at most one point per pixel, the room it asks for).
    #[inline(always)]
    pub fn push(&mut self, p: PointXyzRgba) {
        if let Some(slot) = self.room.get_mut(self.len) {
            *slot = to_wire(p);
            self.len += 1;
        }
    }
}

/// Every `decimation`-th row and column of a cloud's valid points (rows and columns 0,
/// n, 2n, …), in their wire layout: the decimated channel's points, made by the registration
/// pass for that channel alone.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DecimatedPoints {
    pub decimation: usize,
    pub points: WireCloud,
}

impl AsRef<[u8]> for DecimatedPoints {
    fn as_ref(&self) -> &[u8] {
        self.points.as_bytes()
    }
}

impl AsRef<[u8]> for WireCloud {
    fn as_ref(&self) -> &[u8] {
        self.as_bytes()
    }
}

/// A cloud; `height == 1` for dense clouds, the depth image's size for organized ones.
#[derive(Clone, Debug, PartialEq)]
pub struct PointCloud {
    pub width: usize,
    pub height: usize,
    pub points: Vec<PointXyzRgba>,
}

impl PointCloud {
    /// An organized cloud of `width`×`height` invalid points.
    pub fn organized(width: usize, height: usize) -> PointCloud {
        PointCloud {
            width,
            height,
            points: vec![PointXyzRgba::INVALID; width * height],
        }
    }

    pub fn is_organized(&self) -> bool {
        self.height > 1
    }

    pub fn valid_count(&self) -> usize {
        self.points.iter().filter(|p| p.is_valid()).count()
    }

    /// Fills `out` with the valid points of this cloud, in pixel order (reusing its buffer).
    pub fn to_dense(&self, out: &mut PointCloud) {
        out.points.clear();
        out.points
            .extend(self.points.iter().filter(|p| p.is_valid()));
        out.width = out.points.len();
        out.height = 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(x: f32, alpha: u8) -> PointXyzRgba {
        PointXyzRgba {
            x,
            y: -x,
            z: 1.5,
            rgba: [1, 2, 3, alpha],
        }
    }

    #[test]
    fn wire_points_are_the_valid_points_in_their_wire_bytes() {
        let mut cloud = PointCloud::organized(2, 2);
        cloud.points[1] = point(0.25, 255);
        cloud.points[3] = point(-1.0, 0);
        let mut wire = WireCloud::with_capacity(1);
        wire.fill_from(&cloud);
        assert_eq!(wire.len(), 2);
        let expected = [cloud.points[1].wire_bytes(), cloud.points[3].wire_bytes()].concat();
        assert_eq!(wire.as_bytes(), &expected[..]);
        assert_eq!(
            wire.points().collect::<Vec<_>>(),
            vec![cloud.points[1], cloud.points[3]]
        );
        assert_eq!(wire.coloured_count(), 1);
    }

    #[test]
    fn refilling_wire_points_replaces_what_they_held() {
        let mut cloud = PointCloud::organized(3, 1);
        cloud.points.fill(point(1.0, 255));
        let mut wire = WireCloud::with_capacity(3);
        wire.fill_from(&cloud);
        cloud.points[0] = PointXyzRgba::INVALID;
        cloud.points[1] = PointXyzRgba::INVALID;
        wire.fill_from(&cloud);
        assert_eq!(wire.len(), 1);
        assert_eq!(wire.as_bytes().len(), 16);
    }
}
