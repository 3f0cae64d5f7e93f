//! The live server's services (the protocol's `services` capability, JSON encoded): what
//! each is called, its request and response schemas as advertised, and how a request's
//! payload becomes a [`Request`] for the daemon, refused with a reason when malformed.

use serde::Deserialize;
use serde_json::{json, Value};

use crate::control::Request;
use crate::record::writer::ProductChoice;
use crate::source::DeviceRequest;
use crate::usb::motor::LedMode;

/// The one encoding kinectd's services take and answer in.
pub const SERVICE_ENCODING: &str = "json";

/// The services, by id (1, 2, … in this order).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Service {
    StartRecording,
    StopRecording,
    SetTilt,
    SetLed,
    Measure,
}

impl Service {
    pub const ALL: [Service; 5] = [
        Service::StartRecording,
        Service::StopRecording,
        Service::SetTilt,
        Service::SetLed,
        Service::Measure,
    ];

    pub fn id(self) -> u32 {
        Service::ALL
            .iter()
            .position(|s| *s == self)
            .expect("listed") as u32
            + 1
    }

    pub fn from_id(id: u32) -> Option<Service> {
        Service::ALL
            .get(usize::try_from(id).ok()?.checked_sub(1)?)
            .copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            Service::StartRecording => "/kinectd/start_recording",
            Service::StopRecording => "/kinectd/stop_recording",
            Service::SetTilt => "/kinectd/set_tilt",
            Service::SetLed => "/kinectd/set_led",
            Service::Measure => "/kinectd/measure",
        }
    }

    fn type_name(self) -> &'static str {
        match self {
            Service::StartRecording => "kinectd/StartRecording",
            Service::StopRecording => "kinectd/StopRecording",
            Service::SetTilt => "kinectd/SetTilt",
            Service::SetLed => "kinectd/SetLed",
            Service::Measure => "kinectd/Measure",
        }
    }

    /// JSON Schemas of the request and the response.
    fn schemas(self) -> (Value, Value) {
        let object = |properties: Value, required: &[&str]| {
            json!({
                "type": "object",
                "properties": properties,
                "required": required,
                "additionalProperties": false,
            })
        };
        let finished = object(
            json!({
                "path": {"type": "string"},
                "captures": {"type": "integer"},
                "captures_dropped": {"type": "integer"},
                "file_bytes": {"type": "integer"},
            }),
            &["path", "captures", "captures_dropped", "file_bytes"],
        );
        match self {
            Service::StartRecording => (
                object(
                    json!({
                        "name": {"type": "string", "description": "a .mcap file name in the daemon's recording folder; a timestamped one when left out"},
                        "products": {"enum": ["raw", "images", "all"], "description": "products recorded beside the raw frames; the run's --record-products when left out"},
                    }),
                    &[],
                ),
                object(json!({"path": {"type": "string"}}), &["path"]),
            ),
            Service::StopRecording => (object(json!({}), &[]), finished),
            Service::SetTilt => (
                object(
                    json!({"degrees": {"type": "number", "minimum": -31, "maximum": 31}}),
                    &["degrees"],
                ),
                object(json!({"degrees": {"type": "number"}}), &["degrees"]),
            ),
            Service::Measure => (
                object(
                    json!({
                        "polygons": {
                            "type": "array",
                            "description": "polygons on the depth image (or the RGB image with image: rgb), each an array of [u, v] pixel vertices in order",
                            "items": {"type": "array", "minItems": 3, "items": {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2}},
                        },
                        "points": {
                            "type": "array",
                            "description": "points in the depth camera's optical frame (metres), as clicked: two give the distance between the surface points under them, three or more the polygon they outline",
                            "minItems": 2,
                            "maxItems": crate::measure::points::MAX_POINTS,
                            "items": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
                        },
                        "planes": {"type": "integer", "minimum": 1, "maximum": 16, "description": "find this many dominant planes instead"},
                        "boxes": {"type": "boolean", "description": "dimension the boxes standing on the support plane instead"},
                        "threshold_mm": {"type": "number", "exclusiveMinimum": 0, "description": "plane inlier distance, 15 mm by default"},
                        "image": {"enum": ["depth", "rgb"], "description": "the image the polygons' pixels are on, depth by default"},
                    }),
                    &[],
                ),
                json!({"type": "object", "description": "as one frame of `kinectd measure --json` (docs/measure.md), with the capture's sequence and log_time_ns"}),
            ),
            Service::SetLed => {
                let modes = json!({"enum": LED_MODES});
                (
                    object(json!({ "mode": modes }), &["mode"]),
                    object(json!({ "mode": modes }), &["mode"]),
                )
            }
        }
    }
}

const LED_MODES: [&str; 6] = [
    "off",
    "green",
    "red",
    "yellow",
    "blink-green",
    "blink-red-yellow",
];

/// The `advertiseServices` operation for every service.
pub fn advertise_services() -> String {
    let services: Vec<Value> = Service::ALL
        .iter()
        .map(|s| {
            let (request, response) = s.schemas();
            json!({
                "id": s.id(),
                "name": s.name(),
                "type": s.type_name(),
                "requestSchema": request.to_string(),
                "responseSchema": response.to_string(),
            })
        })
        .collect();
    json!({ "op": "advertiseServices", "services": services }).to_string()
}

#[derive(Deserialize)]
#[serde(
    deny_unknown_fields,
    expecting = "a JSON object of \"name\" and \"products\""
)]
struct StartRecording {
    name: Option<String>,
    products: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields, expecting = "an empty JSON object")]
struct Empty {}

#[derive(Deserialize)]
#[serde(deny_unknown_fields, expecting = "a JSON object with \"degrees\"")]
struct SetTilt {
    degrees: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields, expecting = "a JSON object with \"mode\"")]
struct SetLed {
    mode: String,
}

#[derive(Deserialize)]
#[serde(
    deny_unknown_fields,
    expecting = "a JSON object of the measurement's fields"
)]
struct Measure {
    polygons: Option<Vec<Vec<[f64; 2]>>>,
    points: Option<Vec<[f64; 3]>>,
    planes: Option<usize>,
    #[serde(default)]
    boxes: bool,
    threshold_mm: Option<f64>,
    image: Option<String>,
}

/// The request a call to `service` makes, from its payload; an empty payload is `{}`.
pub fn parse_request(service: Service, encoding: &str, payload: &[u8]) -> Result<Request, String> {
    if encoding != SERVICE_ENCODING {
        return Err(format!("kinectd's services take json, not `{encoding}`"));
    }
    let payload = match payload.iter().all(u8::is_ascii_whitespace) {
        true => b"{}".as_slice(),
        false => payload,
    };
    let bad = |e: serde_json::Error| format!("bad request: {e}");
    match service {
        Service::StartRecording => {
            let r: StartRecording = serde_json::from_slice(payload).map_err(bad)?;
            let products = match r.products.as_deref() {
                None => None,
                Some(name) => Some(
                    <ProductChoice as clap::ValueEnum>::from_str(name, false)
                        .map_err(|_| format!("products is raw, images or all, not `{name}`"))?,
                ),
            };
            Ok(Request::StartRecording {
                name: r.name,
                products,
            })
        }
        Service::StopRecording => {
            serde_json::from_slice::<Empty>(payload).map_err(bad)?;
            Ok(Request::StopRecording)
        }
        Service::SetTilt => {
            let r: SetTilt = serde_json::from_slice(payload).map_err(bad)?;
            crate::usb::head::check_tilt(r.degrees).map_err(|e| e.to_string())?;
            Ok(Request::Device(DeviceRequest::SetTilt {
                degrees: r.degrees,
            }))
        }
        Service::SetLed => {
            let r: SetLed = serde_json::from_slice(payload).map_err(bad)?;
            let mode = <LedMode as clap::ValueEnum>::from_str(&r.mode, false).map_err(|_| {
                format!("mode is one of {}, not `{}`", LED_MODES.join(", "), r.mode)
            })?;
            Ok(Request::Device(DeviceRequest::SetLed { mode }))
        }
        Service::Measure => {
            use crate::measure::command::{PolygonImage, Task};
            let r: Measure = serde_json::from_slice(payload).map_err(bad)?;
            let image = match (r.image.as_deref(), &r.polygons) {
                (None | Some("depth"), _) => PolygonImage::Depth,
                (Some("rgb"), Some(_)) => PolygonImage::Rgb,
                (Some("rgb"), None) => return Err("image is for polygons".into()),
                (Some(other), _) => return Err(format!("image is depth or rgb, not `{other}`")),
            };
            let task = match (r.polygons, r.points, r.planes) {
                (None, None, None) if r.boxes => Task::Boxes,
                _ if r.boxes => return Err("give one of polygons, points, planes or boxes".into()),
                (Some(polygons), None, None) => {
                    if polygons.is_empty() {
                        return Err("polygons is empty".into());
                    }
                    // What one request may cost the measurement thread is bounded.
                    if polygons.len() > MAX_POLYGONS {
                        return Err(format!(
                            "at most {MAX_POLYGONS} polygons a request, not {}",
                            polygons.len()
                        ));
                    }
                    if let Some((k, p)) = polygons
                        .iter()
                        .enumerate()
                        .find(|(_, p)| p.len() > MAX_VERTICES)
                    {
                        return Err(format!(
                            "polygon {k} has {} vertices; at most {MAX_VERTICES}",
                            p.len()
                        ));
                    }
                    let mut out = Vec::new();
                    for (k, p) in polygons.into_iter().enumerate() {
                        if p.len() < 3 || p.iter().flatten().any(|c| !c.is_finite()) {
                            return Err(format!(
                                "polygon {k} needs at least 3 vertices of finite [u, v]"
                            ));
                        }
                        out.push(p.into_iter().map(|[u, v]| (u, v)).collect());
                    }
                    Task::Polygons(out, image)
                }
                (None, Some(points), None) => {
                    use crate::measure::points::MAX_POINTS;
                    if !(2..=MAX_POINTS).contains(&points.len()) {
                        return Err(format!(
                            "points holds 2 to {MAX_POINTS} points, not {}",
                            points.len()
                        ));
                    }
                    if let Some(k) = points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
                        return Err(format!("point {k} is not a finite [x, y, z]"));
                    }
                    Task::Points(
                        points
                            .into_iter()
                            .map(|[x, y, z]| nalgebra::Point3::new(x, y, z))
                            .collect(),
                    )
                }
                (None, None, Some(n)) if (1..=16).contains(&n) => Task::Planes(n),
                (None, None, Some(n)) => return Err(format!("planes is 1 to 16, not {n}")),
                _ => return Err("give either polygons, points or planes (or boxes: true)".into()),
            };
            let threshold_m = match r.threshold_mm {
                Some(t) if t.is_finite() && t > 0.0 => Some(t * 1e-3),
                Some(t) => return Err(format!("threshold_mm must be positive, not {t}")),
                None => None,
            };
            Ok(Request::Measure { task, threshold_m })
        }
    }
}

/// Polygons in one `/kinectd/measure` request, and vertices in one polygon: far beyond any
/// drawn outline, and a bound on what a request may cost.
pub const MAX_POLYGONS: usize = 16;
pub const MAX_VERTICES: usize = 256;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_service_is_advertised_with_json_schemas_under_its_id() {
        let advertised: Value = serde_json::from_str(&advertise_services()).unwrap();
        let services = advertised["services"].as_array().unwrap();
        assert_eq!(services.len(), Service::ALL.len());
        for s in services {
            let id = s["id"].as_u64().unwrap() as u32;
            assert_eq!(s["name"], Service::from_id(id).unwrap().name());
            for schema in ["requestSchema", "responseSchema"] {
                let parsed: Value = serde_json::from_str(s[schema].as_str().unwrap()).unwrap();
                assert_eq!(parsed["type"], "object");
            }
        }
        assert_eq!(Service::from_id(0), None);
        assert_eq!(Service::from_id(6), None);
    }

    #[test]
    fn the_led_modes_advertised_are_the_ones_parsed() {
        for mode in LED_MODES {
            let payload = format!("{{\"mode\":\"{mode}\"}}");
            assert!(
                parse_request(Service::SetLed, "json", payload.as_bytes()).is_ok(),
                "{mode}"
            );
        }
    }

    #[test]
    fn requests_parse_with_defaults_and_malformed_ones_say_why() {
        assert_eq!(
            parse_request(Service::StartRecording, "json", b""),
            Ok(Request::StartRecording {
                name: None,
                products: None
            })
        );
        assert_eq!(
            parse_request(
                Service::StartRecording,
                "json",
                br#"{"name":"a.mcap","products":"all"}"#
            ),
            Ok(Request::StartRecording {
                name: Some("a.mcap".into()),
                products: Some(ProductChoice::All)
            })
        );
        assert_eq!(
            parse_request(Service::SetTilt, "json", br#"{"degrees":-12.5}"#),
            Ok(Request::Device(DeviceRequest::SetTilt { degrees: -12.5 }))
        );
        for (service, payload, says) in [
            (Service::SetTilt, r#"{"degrees":45}"#.as_bytes(), "31"),
            (Service::SetTilt, br#"{"deg":4}"#, "unknown field"),
            (Service::SetLed, br#"{"mode":"purple"}"#, "purple"),
            (Service::StopRecording, b"\xff", "bad request"),
            // Said as what it should be, not as the Rust type behind it.
            (
                Service::StartRecording,
                br#"["a.mcap"]"#,
                r#"expected a JSON object of "name" and "products""#,
            ),
            (Service::StartRecording, br#"{"products":"most"}"#, "most"),
            (
                Service::Measure,
                br#"{}"#,
                "either polygons, points or planes",
            ),
            (
                Service::Measure,
                br#"{"points":[[0,0,1]]}"#,
                "2 to 256 points",
            ),
            (
                Service::Measure,
                br#"{"points":[[0,0,1],[0,0,2]],"planes":2}"#,
                "either polygons, points or planes",
            ),
            (
                Service::Measure,
                br#"{"polygons":[[[1,2],[3,4]]]}"#,
                "3 vertices",
            ),
            (Service::Measure, br#"{"planes":20}"#, "1 to 16"),
            (
                Service::Measure,
                format!(
                    r#"{{"polygons":[{}]}}"#,
                    vec!["[[1,2],[3,4],[5,6]]"; 17].join(",")
                )
                .as_bytes(),
                "at most 16 polygons",
            ),
            (
                Service::Measure,
                format!(r#"{{"polygons":[[{}]]}}"#, vec!["[1,2]"; 257].join(",")).as_bytes(),
                "at most 256",
            ),
            (
                Service::Measure,
                br#"{"planes":2,"threshold_mm":-1}"#,
                "positive",
            ),
        ] {
            let e = parse_request(service, "json", payload).unwrap_err();
            assert!(e.contains(says), "{e}");
        }
        let e = parse_request(Service::SetTilt, "cdr", b"{}").unwrap_err();
        assert!(e.contains("cdr"), "{e}");
    }
}
