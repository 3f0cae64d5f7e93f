//! What the chain is asked to compute for a capture: the recorder's, the live sinks' and
//! the measurements' wants, joined ([`Demand::union`]), so nothing is computed that nobody takes.

/// What the chain computes for a capture. Metric depth is always computed (everything else
/// starts from it, and the run reports its coverage); the registered image and the two forms
/// of the cloud come from one registration pass, each written only when asked for.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Demand {
    /// Colour (demosaiced RGB) for the images or to colour the cloud.
    pub rgb: bool,
    /// Depth on the RGB camera's grid (the z-buffered registered image).
    pub registered_depth: bool,
    /// The organized cloud, one point per depth pixel (the organized and decimated
    /// channels, measurements).
    pub organized_cloud: bool,
    /// The valid points in their wire layout (the points channel, recorded clouds).
    pub points: bool,
    /// Every n-th row and column of the valid points, in their wire layout (the decimated
    /// channel, recordings of a decimated cloud); 0: not wanted.
    pub decimated_points: u8,
}

impl Demand {
    pub const NOTHING: Demand = Demand {
        rgb: false,
        registered_depth: false,
        organized_cloud: false,
        points: false,
        decimated_points: 0,
    };
    /// Every product but a decimated cloud (which the organized one holds).
    pub const EVERYTHING: Demand = Demand {
        rgb: true,
        registered_depth: true,
        organized_cloud: true,
        points: true,
        decimated_points: 0,
    };
    /// The organized cloud, coloured: what measurements start from.
    pub const ORGANIZED_CLOUD: Demand = Demand {
        rgb: true,
        registered_depth: false,
        organized_cloud: true,
        points: false,
        decimated_points: 0,
    };

    /// Every `decimation`-th row and column of the coloured cloud (1 is the whole cloud).
    pub fn decimated_cloud(decimation: usize) -> Demand {
        match u8::try_from(decimation) {
            Ok(0 | 1) => Demand {
                rgb: true,
                points: true,
                ..Demand::NOTHING
            },
            Ok(n) => Demand {
                rgb: true,
                decimated_points: n,
                ..Demand::NOTHING
            },
            // Not a decimation any setting allows: the organized cloud holds every one.
            Err(_) => Demand::ORGANIZED_CLOUD,
        }
    }

    pub fn union(self, other: Demand) -> Demand {
        let (decimated_points, organized_fallback) =
            match (self.decimated_points, other.decimated_points) {
                (0, n) | (n, 0) => (n, false),
                (a, b) if a == b => (a, false),
                // Two decimations: one pass makes one; both are taken from the organized cloud.
                _ => (0, true),
            };
        Demand {
            rgb: self.rgb || other.rgb,
            registered_depth: self.registered_depth || other.registered_depth,
            organized_cloud: self.organized_cloud || other.organized_cloud || organized_fallback,
            points: self.points || other.points,
            decimated_points,
        }
    }

    /// Whether the registration pass runs at all.
    pub fn registration(self) -> bool {
        self.registered_depth || self.organized_cloud || self.points || self.decimated_points > 0
    }
}
