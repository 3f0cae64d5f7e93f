//! RIHS01 type hashes (ROS 2's REP 2011) of the ROS 2 messages kinectd publishes: the SHA-256
//! of a type's description (its fields, and every type it uses, in a fixed JSON form), which
//! ROS 2 Jazzy and later name in every topic key on Zenoh (`rmw_zenoh`) so that publishers and
//! subscribers of different definitions never meet. Computed from the same `ros2msg`
//! definitions the schemas carry, so a key and its schema cannot disagree.

use sha2::{Digest, Sha256};

use crate::channels::ros2;

/// `type_description_interfaces/FieldType` ids of the primitive types the definitions use.
fn primitive_type_id(name: &str) -> Option<u8> {
    Some(match name {
        "int8" => 2,
        "uint8" => 3,
        "int16" => 4,
        "uint16" => 5,
        "int32" => 6,
        "uint32" => 7,
        "int64" => 8,
        "uint64" => 9,
        "float32" => 10,
        "float64" => 11,
        "char" => 13,
        "bool" => 15,
        "byte" => 16,
        "string" => 17,
        _ => return None,
    })
}

/// Added to a type's id for a fixed-size array of it, and for an unbounded sequence.
const ARRAY: u8 = 48;
const UNBOUNDED_SEQUENCE: u8 = 144;
/// The id of a field whose type is a message.
const NESTED_TYPE: u8 = 1;

struct Field<'a> {
    name: &'a str,
    type_id: u8,
    capacity: usize,
    nested: String,
}

/// `pkg/Type` as a definition names a message, in full: `pkg/msg/Type`.
fn full_name(short: &str) -> String {
    match short.split_once('/') {
        Some((package, name)) => format!("{package}/msg/{name}"),
        None => short.to_string(),
    }
}

/// The fields of one message's definition (constants and comments are no part of a type's
/// description).
fn fields(definition: &str) -> Option<Vec<Field<'_>>> {
    let mut fields = Vec::new();
    for line in definition.lines() {
        let line = line.split('#').next().unwrap_or_default().trim();
        let mut words = line.split_whitespace();
        let (Some(type_name), Some(name)) = (words.next(), words.next()) else {
            continue;
        };
        if name.contains('=') || words.next().is_some_and(|w| w.starts_with('=')) {
            continue;
        }
        let (base, array) = match type_name.split_once('[') {
            Some((base, rest)) => (base, Some(rest.strip_suffix(']')?)),
            None => (type_name, None),
        };
        let (mut type_id, nested) = match primitive_type_id(base) {
            Some(id) => (id, String::new()),
            None => (NESTED_TYPE, full_name(base)),
        };
        let mut capacity = 0;
        match array {
            None => {}
            Some("") => type_id += UNBOUNDED_SEQUENCE,
            Some(size) => {
                capacity = size.parse().ok()?;
                type_id += ARRAY;
            }
        }
        fields.push(Field {
            name,
            type_id,
            capacity,
            nested,
        });
    }
    Some(fields)
}

/// One type's description in the hashed form (keys in this order, `", "` and `": "` between
/// items, as ROS 2's generator writes it).
fn describe(out: &mut String, type_name: &str, fields: &[Field<'_>]) {
    out.push_str(&format!("{{\"type_name\": \"{type_name}\", \"fields\": ["));
    for (i, f) in fields.iter().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        out.push_str(&format!(
            "{{\"name\": \"{}\", \"type\": {{\"type_id\": {}, \"capacity\": {}, \"string_capacity\": 0, \"nested_type_name\": \"{}\"}}}}",
            f.name, f.type_id, f.capacity, f.nested
        ));
    }
    out.push_str("]}");
}

/// The RIHS01 hash of `type_name` (`RIHS01_` and 64 hex digits), for the types
/// [`ros2::schema`] defines; `None` for others.
pub fn rihs01(type_name: &str) -> Option<String> {
    let schema = ros2::schema(type_name)?;
    // The schema is the type's definition, then each type it uses after a separator line
    // and `MSG: pkg/Type`.
    let mut blocks = schema.split("\n=").map(|b| b.trim_start_matches('='));
    let main = blocks.next()?;
    let mut referenced: Vec<(String, &str)> = Vec::new();
    for block in blocks {
        let block = block.trim_start_matches('\n');
        let (header, body) = block.split_once('\n').unwrap_or((block, ""));
        referenced.push((full_name(header.strip_prefix("MSG: ")?.trim()), body));
    }
    referenced.sort_by(|a, b| a.0.cmp(&b.0));
    let mut text = String::from("{\"type_description\": ");
    describe(&mut text, type_name, &fields(main)?);
    text.push_str(", \"referenced_type_descriptions\": [");
    for (i, (name, body)) in referenced.iter().enumerate() {
        if i > 0 {
            text.push_str(", ");
        }
        describe(&mut text, name, &fields(body)?);
    }
    text.push_str("]}");
    let digest = Sha256::digest(text.as_bytes());
    let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
    Some(format!("RIHS01_{hex}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    // The hashes ROS 2 Jazzy's own nodes publish these types under, as rmw_zenoh users' keys
    // show them (e.g. ZettaScaleLabs/zenoh-ros-examples, `ros2 topic list` dumps in public
    // repositories): ground truth from outside kinectd.
    #[test]
    fn the_hashes_are_those_ros_2_publishes_its_types_under() {
        assert_eq!(
            rihs01(ros2::POINT_CLOUD2).unwrap(),
            "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5"
        );
        assert_eq!(
            rihs01(ros2::TF_MESSAGE).unwrap(),
            "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
        );
        assert_eq!(
            rihs01(ros2::IMAGE).unwrap(),
            "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"
        );
    }

    #[test]
    fn every_type_kinectd_publishes_has_a_hash_of_its_own() {
        let types = [
            ros2::IMAGE,
            ros2::COMPRESSED_IMAGE,
            ros2::CAMERA_INFO,
            ros2::POINT_CLOUD2,
            ros2::TF_MESSAGE,
        ];
        let mut hashes: Vec<String> = types.iter().map(|t| rihs01(t).unwrap()).collect();
        assert!(hashes.iter().all(|h| h.len() == 7 + 64));
        hashes.sort();
        hashes.dedup();
        assert_eq!(hashes.len(), types.len());
        assert!(rihs01("std_msgs/msg/String").is_none());
    }

    #[test]
    fn constants_are_no_part_of_a_types_description() {
        let with = fields("uint8 INT8=1\nuint8 FLOAT32 = 7\nstring name\nuint32[9] k\n").unwrap();
        let names: Vec<_> = with
            .iter()
            .map(|f| (f.name, f.type_id, f.capacity))
            .collect();
        assert_eq!(names, [("name", 17, 0), ("k", 7 + ARRAY, 9)]);
    }
}
