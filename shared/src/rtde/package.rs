//! Package framing and the message of each package type.

use super::HEADER_LEN;
use std::fmt;

/// RTDE package type codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum PackageType {
    RequestProtocolVersion = b'V',
    GetUrControlVersion = b'v',
    TextMessage = b'M',
    DataPackage = b'U',
    SetupOutputs = b'O',
    SetupInputs = b'I',
    Start = b'S',
    Pause = b'P',
}

impl PackageType {
    pub fn from_code(code: u8) -> Option<PackageType> {
        Some(match code {
            b'V' => PackageType::RequestProtocolVersion,
            b'v' => PackageType::GetUrControlVersion,
            b'M' => PackageType::TextMessage,
            b'U' => PackageType::DataPackage,
            b'O' => PackageType::SetupOutputs,
            b'I' => PackageType::SetupInputs,
            b'S' => PackageType::Start,
            b'P' => PackageType::Pause,
            _ => return None,
        })
    }

    pub fn code(self) -> u8 {
        self as u8
    }

    /// UR's name of the package type.
    pub fn name(self) -> &'static str {
        match self {
            PackageType::RequestProtocolVersion => "RTDE_REQUEST_PROTOCOL_VERSION",
            PackageType::GetUrControlVersion => "RTDE_GET_URCONTROL_VERSION",
            PackageType::TextMessage => "RTDE_TEXT_MESSAGE",
            PackageType::DataPackage => "RTDE_DATA_PACKAGE",
            PackageType::SetupOutputs => "RTDE_CONTROL_PACKAGE_SETUP_OUTPUTS",
            PackageType::SetupInputs => "RTDE_CONTROL_PACKAGE_SETUP_INPUTS",
            PackageType::Start => "RTDE_CONTROL_PACKAGE_START",
            PackageType::Pause => "RTDE_CONTROL_PACKAGE_PAUSE",
        }
    }
}

impl fmt::Display for PackageType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "'{}' ({})", self.code() as char, self.name())
    }
}

/// Who sent a package: the same type code means a request from a client and a reply from the
/// controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    FromClient,
    FromController,
}

/// What was wrong with a package.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RtdeErrorKind {
    /// The size field is below the header length.
    BadSize(u16),
    /// Unknown package type code.
    UnknownType(u8),
    /// The payload ended early: `needed` bytes were required at the offset.
    Truncated { needed: usize, available: usize },
    /// Bytes left over after the message.
    TrailingBytes(usize),
    /// A string field is not UTF-8.
    NotUtf8,
    /// The message is too long to encode in one package.
    TooLong(usize),
    /// A data package for a recipe id other than the one being decoded.
    WrongRecipe { expected: u8, got: u8 },
    /// A setup reply answered `NOT_FOUND` or `IN_USE` (or an unknown type) for a variable.
    Variable { name: String, answer: String },
    /// The number of types in a setup reply differs from the number of requested variables.
    VariableCount { requested: usize, answered: usize },
    /// A value does not match the recipe's type for that field.
    TypeMismatch {
        field: String,
        expected: &'static str,
    },
}

/// A malformed package: the package type (if it was read) and the byte offset of the problem,
/// counted from the start of the package (the size field).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub struct RtdeError {
    pub package: Option<PackageType>,
    pub offset: usize,
    pub kind: RtdeErrorKind,
}

impl fmt::Display for RtdeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.package {
            Some(p) => write!(f, "RTDE package {p} at byte offset {}: ", self.offset)?,
            None => write!(f, "RTDE package at byte offset {}: ", self.offset)?,
        }
        match &self.kind {
            RtdeErrorKind::BadSize(s) => write!(f, "size field {s} is below the 3-byte header"),
            RtdeErrorKind::UnknownType(c) => write!(f, "unknown package type 0x{c:02x}"),
            RtdeErrorKind::Truncated { needed, available } => {
                write!(f, "truncated: needs {needed} more bytes, {available} left")
            }
            RtdeErrorKind::TrailingBytes(n) => write!(f, "{n} unexpected trailing bytes"),
            RtdeErrorKind::NotUtf8 => write!(f, "string is not valid UTF-8"),
            RtdeErrorKind::TooLong(n) => write!(f, "{n} bytes do not fit in one package"),
            RtdeErrorKind::WrongRecipe { expected, got } => {
                write!(
                    f,
                    "data package for recipe {got}, expected recipe {expected}"
                )
            }
            RtdeErrorKind::Variable { name, answer } => {
                write!(f, "variable `{name}` answered {answer}")
            }
            RtdeErrorKind::VariableCount {
                requested,
                answered,
            } => write!(
                f,
                "{requested} variables requested, {answered} types answered"
            ),
            RtdeErrorKind::TypeMismatch { field, expected } => {
                write!(f, "value for `{field}` is not of type {expected}")
            }
        }
    }
}

/// One RTDE message; string and payload fields borrow from the package bytes.
#[derive(Debug, Clone, PartialEq)]
pub enum Message<'a> {
    /// Client: request a protocol version.
    RequestProtocolVersion {
        version: u16,
    },
    /// Controller: whether the version was accepted.
    ProtocolVersionReply {
        accepted: bool,
    },
    /// Client: ask for the controller's software version.
    GetUrControlVersion,
    /// Controller: its software version.
    UrControlVersion {
        major: u32,
        minor: u32,
        bugfix: u32,
        build: u32,
    },
    /// Either side: a text message (protocol v2 layout).
    TextMessage {
        message: &'a str,
        source: &'a str,
        level: u8,
    },
    /// Client: subscribe to outputs at `frequency` Hz; `variables` comma-separated.
    SetupOutputs {
        frequency: f64,
        variables: &'a str,
    },
    /// Controller: the output recipe id and the comma-separated type of each variable.
    SetupOutputsReply {
        recipe_id: u8,
        types: &'a str,
    },
    /// Client: register an input recipe; `variables` comma-separated.
    SetupInputs {
        variables: &'a str,
    },
    /// Controller: the input recipe id (0 on failure) and types (`IN_USE`, `NOT_FOUND`).
    SetupInputsReply {
        recipe_id: u8,
        types: &'a str,
    },
    /// Client: start the output stream.
    Start,
    StartReply {
        accepted: bool,
    },
    /// Client: pause the output stream.
    Pause,
    PauseReply {
        accepted: bool,
    },
    /// Either side: values of a recipe (outputs from the controller, inputs from a client).
    DataPackage {
        recipe_id: u8,
        payload: &'a [u8],
    },
}

impl Message<'_> {
    pub fn package_type(&self) -> PackageType {
        match self {
            Message::RequestProtocolVersion { .. } | Message::ProtocolVersionReply { .. } => {
                PackageType::RequestProtocolVersion
            }
            Message::GetUrControlVersion | Message::UrControlVersion { .. } => {
                PackageType::GetUrControlVersion
            }
            Message::TextMessage { .. } => PackageType::TextMessage,
            Message::SetupOutputs { .. } | Message::SetupOutputsReply { .. } => {
                PackageType::SetupOutputs
            }
            Message::SetupInputs { .. } | Message::SetupInputsReply { .. } => {
                PackageType::SetupInputs
            }
            Message::Start | Message::StartReply { .. } => PackageType::Start,
            Message::Pause | Message::PauseReply { .. } => PackageType::Pause,
            Message::DataPackage { .. } => PackageType::DataPackage,
        }
    }

    /// Appends the whole package (header included) to `out`.
    pub fn encode(&self, out: &mut Vec<u8>) -> Result<(), RtdeError> {
        let start = out.len();
        out.extend_from_slice(&[0, 0, self.package_type().code()]);
        match *self {
            Message::RequestProtocolVersion { version } => {
                out.extend_from_slice(&version.to_be_bytes())
            }
            Message::ProtocolVersionReply { accepted }
            | Message::StartReply { accepted }
            | Message::PauseReply { accepted } => out.push(accepted as u8),
            Message::GetUrControlVersion | Message::Start | Message::Pause => {}
            Message::UrControlVersion {
                major,
                minor,
                bugfix,
                build,
            } => {
                for v in [major, minor, bugfix, build] {
                    out.extend_from_slice(&v.to_be_bytes());
                }
            }
            Message::TextMessage {
                message,
                source,
                level,
            } => {
                for s in [message, source] {
                    let len = u8::try_from(s.len()).map_err(|_| RtdeError {
                        package: Some(PackageType::TextMessage),
                        offset: out.len() - start,
                        kind: RtdeErrorKind::TooLong(s.len()),
                    })?;
                    out.push(len);
                    out.extend_from_slice(s.as_bytes());
                }
                out.push(level);
            }
            Message::SetupOutputs {
                frequency,
                variables,
            } => {
                out.extend_from_slice(&frequency.to_be_bytes());
                out.extend_from_slice(variables.as_bytes());
            }
            Message::SetupOutputsReply { recipe_id, types }
            | Message::SetupInputsReply { recipe_id, types } => {
                out.push(recipe_id);
                out.extend_from_slice(types.as_bytes());
            }
            Message::SetupInputs { variables } => out.extend_from_slice(variables.as_bytes()),
            Message::DataPackage { recipe_id, payload } => {
                out.push(recipe_id);
                out.extend_from_slice(payload);
            }
        }
        let len = out.len() - start;
        let size = u16::try_from(len).map_err(|_| RtdeError {
            package: Some(self.package_type()),
            offset: 0,
            kind: RtdeErrorKind::TooLong(len),
        })?;
        out[start..start + 2].copy_from_slice(&size.to_be_bytes());
        Ok(())
    }
}

/// A framed package found at the start of a byte buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame<'a> {
    pub package: PackageType,
    /// The bytes after the header.
    pub payload: &'a [u8],
    /// Bytes the whole package occupies in the buffer.
    pub len: usize,
}

/// Finds the first package in `buf`: `Ok(None)` if more bytes are needed.
pub fn next_frame(buf: &[u8]) -> Result<Option<Frame<'_>>, RtdeError> {
    if buf.len() < HEADER_LEN {
        return Ok(None);
    }
    let size = u16::from_be_bytes([buf[0], buf[1]]);
    let package = PackageType::from_code(buf[2]).ok_or(RtdeError {
        package: None,
        offset: 2,
        kind: RtdeErrorKind::UnknownType(buf[2]),
    })?;
    if usize::from(size) < HEADER_LEN {
        return Err(RtdeError {
            package: Some(package),
            offset: 0,
            kind: RtdeErrorKind::BadSize(size),
        });
    }
    let len = usize::from(size);
    if buf.len() < len {
        return Ok(None);
    }
    Ok(Some(Frame {
        package,
        payload: &buf[HEADER_LEN..len],
        len,
    }))
}

/// Reads a payload field by field, with offsets for errors.
struct Reader<'a> {
    package: PackageType,
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn error(&self, kind: RtdeErrorKind) -> RtdeError {
        RtdeError {
            package: Some(self.package),
            offset: HEADER_LEN + self.pos,
            kind,
        }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], RtdeError> {
        let available = self.bytes.len() - self.pos;
        if available < n {
            return Err(self.error(RtdeErrorKind::Truncated {
                needed: n,
                available,
            }));
        }
        let s = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8, RtdeError> {
        Ok(self.take(1)?[0])
    }

    fn u16(&mut self) -> Result<u16, RtdeError> {
        let b = self.take(2)?;
        Ok(u16::from_be_bytes([b[0], b[1]]))
    }

    fn u32(&mut self) -> Result<u32, RtdeError> {
        let b = self.take(4)?;
        Ok(u32::from_be_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn f64(&mut self) -> Result<f64, RtdeError> {
        let mut a = [0u8; 8];
        a.copy_from_slice(self.take(8)?);
        Ok(f64::from_be_bytes(a))
    }

    fn str(&mut self, n: usize) -> Result<&'a str, RtdeError> {
        let at = self.pos;
        let b = self.take(n)?;
        std::str::from_utf8(b).map_err(|_| RtdeError {
            package: Some(self.package),
            offset: HEADER_LEN + at,
            kind: RtdeErrorKind::NotUtf8,
        })
    }

    fn rest(&mut self) -> &'a [u8] {
        let s = &self.bytes[self.pos..];
        self.pos = self.bytes.len();
        s
    }

    fn rest_str(&mut self) -> Result<&'a str, RtdeError> {
        let n = self.bytes.len() - self.pos;
        self.str(n)
    }

    fn finish<T>(&self, value: T) -> Result<T, RtdeError> {
        let left = self.bytes.len() - self.pos;
        if left == 0 {
            Ok(value)
        } else {
            Err(self.error(RtdeErrorKind::TrailingBytes(left)))
        }
    }
}

/// Decodes the message of a framed package sent in `direction`.
pub fn decode<'a>(frame: &Frame<'a>, direction: Direction) -> Result<Message<'a>, RtdeError> {
    let mut r = Reader {
        package: frame.package,
        bytes: frame.payload,
        pos: 0,
    };
    use Direction::*;
    let msg = match (frame.package, direction) {
        (PackageType::RequestProtocolVersion, FromClient) => {
            Message::RequestProtocolVersion { version: r.u16()? }
        }
        (PackageType::RequestProtocolVersion, FromController) => Message::ProtocolVersionReply {
            accepted: r.u8()? != 0,
        },
        (PackageType::GetUrControlVersion, FromClient) => Message::GetUrControlVersion,
        (PackageType::GetUrControlVersion, FromController) => Message::UrControlVersion {
            major: r.u32()?,
            minor: r.u32()?,
            bugfix: r.u32()?,
            build: r.u32()?,
        },
        (PackageType::TextMessage, _) => {
            let n = usize::from(r.u8()?);
            let message = r.str(n)?;
            let n = usize::from(r.u8()?);
            let source = r.str(n)?;
            let level = r.u8()?;
            Message::TextMessage {
                message,
                source,
                level,
            }
        }
        (PackageType::SetupOutputs, FromClient) => Message::SetupOutputs {
            frequency: r.f64()?,
            variables: r.rest_str()?,
        },
        (PackageType::SetupOutputs, FromController) => Message::SetupOutputsReply {
            recipe_id: r.u8()?,
            types: r.rest_str()?,
        },
        (PackageType::SetupInputs, FromClient) => Message::SetupInputs {
            variables: r.rest_str()?,
        },
        (PackageType::SetupInputs, FromController) => Message::SetupInputsReply {
            recipe_id: r.u8()?,
            types: r.rest_str()?,
        },
        (PackageType::Start, FromClient) => Message::Start,
        (PackageType::Start, FromController) => Message::StartReply {
            accepted: r.u8()? != 0,
        },
        (PackageType::Pause, FromClient) => Message::Pause,
        (PackageType::Pause, FromController) => Message::PauseReply {
            accepted: r.u8()? != 0,
        },
        (PackageType::DataPackage, _) => Message::DataPackage {
            recipe_id: r.u8()?,
            payload: r.rest(),
        },
    };
    r.finish(msg)
}

/// Splits a comma-separated variable or type list the way the controller does: a trailing comma
/// (which ur_rtde sends) and surrounding whitespace are ignored.
pub fn split_list(list: &str) -> impl Iterator<Item = &str> {
    list.trim_end_matches(',')
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
}
