//! The wire format of Universal Robots' Real-Time Data Exchange (RTDE), protocol version 2.
//!
//! Shared by `controller-rt`'s UR3e client and `sim`'s emulated UR3e controller, so both ends of
//! every loopback test speak exactly the same bytes. Facts of the protocol (from UR's client
//! libraries, summarised in `notes/rtde.md` of the project's shared folder):
//!
//! - TCP port 30004, big-endian. Every package is `u16 size` (including the 3 header bytes),
//!   `u8 type`, payload.
//! - Types: `V` request protocol version, `v` get URControl version, `M` text message, `U` data
//!   package, `O` setup outputs, `I` setup inputs, `S` start, `P` pause. The same type code is used
//!   for a request and its reply; which one a package is depends on who sent it ([`Direction`]).
//! - Setup replies carry a recipe id and the comma-separated type of each requested variable, or
//!   `NOT_FOUND` / `IN_USE` in its place.
//!
//! Decoding never panics and never allocates: malformed bytes give an [`RtdeError`] naming the
//! package type and the byte offset of the problem.

mod package;
mod recipe;
mod types;

pub use package::*;
pub use recipe::*;
pub use types::*;

/// TCP port of the RTDE interface.
pub const RTDE_PORT: u16 = 30004;
/// The protocol version this implementation speaks.
pub const PROTOCOL_VERSION: u16 = 2;
/// Bytes of the package header (`u16 size`, `u8 type`).
pub const HEADER_LEN: usize = 3;
/// The controller rejects variable lists longer than this, bytes.
pub const MAX_VARIABLE_LIST_LEN: usize = 2048;
