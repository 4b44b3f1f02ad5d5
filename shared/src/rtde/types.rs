//! RTDE field types and the name -> type table of the controller's variables.

use std::collections::HashMap;
use std::sync::OnceLock;

/// The wire type of one RTDE variable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FieldType {
    Bool,
    Uint8,
    Uint32,
    Uint64,
    Int32,
    Double,
    Vector3d,
    Vector6d,
    Vector6Int32,
    Vector6Uint32,
}

impl FieldType {
    pub const ALL: [FieldType; 10] = [
        FieldType::Bool,
        FieldType::Uint8,
        FieldType::Uint32,
        FieldType::Uint64,
        FieldType::Int32,
        FieldType::Double,
        FieldType::Vector3d,
        FieldType::Vector6d,
        FieldType::Vector6Int32,
        FieldType::Vector6Uint32,
    ];

    /// Encoded size, bytes.
    pub const fn size(self) -> usize {
        match self {
            FieldType::Bool | FieldType::Uint8 => 1,
            FieldType::Uint32 | FieldType::Int32 => 4,
            FieldType::Uint64 | FieldType::Double => 8,
            FieldType::Vector3d => 24,
            FieldType::Vector6d => 48,
            FieldType::Vector6Int32 | FieldType::Vector6Uint32 => 24,
        }
    }

    /// The name used in setup replies and the field table.
    pub const fn name(self) -> &'static str {
        match self {
            FieldType::Bool => "BOOL",
            FieldType::Uint8 => "UINT8",
            FieldType::Uint32 => "UINT32",
            FieldType::Uint64 => "UINT64",
            FieldType::Int32 => "INT32",
            FieldType::Double => "DOUBLE",
            FieldType::Vector3d => "VECTOR3D",
            FieldType::Vector6d => "VECTOR6D",
            FieldType::Vector6Int32 => "VECTOR6INT32",
            FieldType::Vector6Uint32 => "VECTOR6UINT32",
        }
    }

    pub fn from_name(name: &str) -> Option<FieldType> {
        FieldType::ALL.into_iter().find(|t| t.name() == name)
    }
}

impl std::fmt::Display for FieldType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The variables a UR controller (software 5.x) knows, with their types: 419 names transcribed
/// from Universal Robots' client library (`data_package.cpp`).
const FIELD_TABLE_JSON: &str = include_str!("../../data/rtde_field_types.json");

fn field_table() -> &'static HashMap<String, FieldType> {
    static TABLE: OnceLock<HashMap<String, FieldType>> = OnceLock::new();
    TABLE.get_or_init(|| {
        // The table ships inside the crate and is checked by a unit test, so a parse failure
        // here is a build defect, not an input error.
        let raw: HashMap<String, String> =
            serde_json::from_str(FIELD_TABLE_JSON).expect("shipped RTDE field table is valid JSON");
        raw.into_iter()
            .filter_map(|(name, ty)| FieldType::from_name(&ty).map(|t| (name, t)))
            .collect()
    })
}

/// The type of a controller variable, or `None` if the controller does not know the name.
pub fn field_type(name: &str) -> Option<FieldType> {
    field_table().get(name).copied()
}

/// Every variable name the controller knows (unordered).
pub fn field_names() -> impl Iterator<Item = &'static str> {
    field_table().keys().map(String::as_str)
}

/// Whether a variable may be written by a client (an input) rather than only read.
pub fn is_input_field(name: &str) -> bool {
    name.starts_with("input_")
        || name.starts_with("speed_slider_")
        || name.starts_with("standard_digital_output")
        || name.starts_with("configurable_digital_output")
        || name.starts_with("standard_analog_output")
        || name.starts_with("tool_digital_output")
        || name == "external_force_torque"
}

/// One decoded variable value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    Bool(bool),
    Uint8(u8),
    Uint32(u32),
    Uint64(u64),
    Int32(i32),
    Double(f64),
    Vector3d([f64; 3]),
    Vector6d([f64; 6]),
    Vector6Int32([i32; 6]),
    Vector6Uint32([u32; 6]),
}

impl Value {
    pub fn field_type(&self) -> FieldType {
        match self {
            Value::Bool(_) => FieldType::Bool,
            Value::Uint8(_) => FieldType::Uint8,
            Value::Uint32(_) => FieldType::Uint32,
            Value::Uint64(_) => FieldType::Uint64,
            Value::Int32(_) => FieldType::Int32,
            Value::Double(_) => FieldType::Double,
            Value::Vector3d(_) => FieldType::Vector3d,
            Value::Vector6d(_) => FieldType::Vector6d,
            Value::Vector6Int32(_) => FieldType::Vector6Int32,
            Value::Vector6Uint32(_) => FieldType::Vector6Uint32,
        }
    }

    /// The zero value of a type.
    pub fn zero(ty: FieldType) -> Value {
        match ty {
            FieldType::Bool => Value::Bool(false),
            FieldType::Uint8 => Value::Uint8(0),
            FieldType::Uint32 => Value::Uint32(0),
            FieldType::Uint64 => Value::Uint64(0),
            FieldType::Int32 => Value::Int32(0),
            FieldType::Double => Value::Double(0.0),
            FieldType::Vector3d => Value::Vector3d([0.0; 3]),
            FieldType::Vector6d => Value::Vector6d([0.0; 6]),
            FieldType::Vector6Int32 => Value::Vector6Int32([0; 6]),
            FieldType::Vector6Uint32 => Value::Vector6Uint32([0; 6]),
        }
    }

    /// Decodes a value of type `ty` from exactly `ty.size()` big-endian bytes.
    ///
    /// The caller guarantees the length (a [`crate::rtde::Recipe`] checks it once per package).
    pub(crate) fn decode(ty: FieldType, b: &[u8]) -> Value {
        fn f64_at(b: &[u8], i: usize) -> f64 {
            let mut a = [0u8; 8];
            a.copy_from_slice(&b[i * 8..i * 8 + 8]);
            f64::from_be_bytes(a)
        }
        fn u32_at(b: &[u8], i: usize) -> u32 {
            let mut a = [0u8; 4];
            a.copy_from_slice(&b[i * 4..i * 4 + 4]);
            u32::from_be_bytes(a)
        }
        match ty {
            FieldType::Bool => Value::Bool(b[0] != 0),
            FieldType::Uint8 => Value::Uint8(b[0]),
            FieldType::Uint32 => Value::Uint32(u32_at(b, 0)),
            FieldType::Int32 => Value::Int32(u32_at(b, 0) as i32),
            FieldType::Uint64 => {
                let mut a = [0u8; 8];
                a.copy_from_slice(&b[..8]);
                Value::Uint64(u64::from_be_bytes(a))
            }
            FieldType::Double => Value::Double(f64_at(b, 0)),
            FieldType::Vector3d => Value::Vector3d(std::array::from_fn(|i| f64_at(b, i))),
            FieldType::Vector6d => Value::Vector6d(std::array::from_fn(|i| f64_at(b, i))),
            FieldType::Vector6Int32 => {
                Value::Vector6Int32(std::array::from_fn(|i| u32_at(b, i) as i32))
            }
            FieldType::Vector6Uint32 => Value::Vector6Uint32(std::array::from_fn(|i| u32_at(b, i))),
        }
    }

    /// Appends the big-endian encoding.
    pub fn encode(&self, out: &mut Vec<u8>) {
        match *self {
            Value::Bool(v) => out.push(v as u8),
            Value::Uint8(v) => out.push(v),
            Value::Uint32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Int32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Uint64(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Double(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Vector3d(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6d(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6Int32(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6Uint32(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
        }
    }

    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            Value::Double(v) => Some(v),
            Value::Int32(v) => Some(v.into()),
            Value::Uint32(v) => Some(v.into()),
            Value::Uint8(v) => Some(v.into()),
            Value::Bool(v) => Some(if v { 1.0 } else { 0.0 }),
            _ => None,
        }
    }

    pub fn as_vector6d(&self) -> Option<[f64; 6]> {
        match *self {
            Value::Vector6d(v) => Some(v),
            _ => None,
        }
    }
}
