//! Tandem home agent: the 1 kHz real-time loop ([`rt`]), robot drivers ([`drivers`], including
//! the simulated robots and people of `sim`), the peer-to-peer TIL teleoperation link
//! ([`teleop_link`]) and the cycle that wires driver, controllers, safety supervisor and link
//! together for `agent run` ([`session`]). The mathematics (controllers, safety
//! limits, wire formats, simulated plants) lives in `lar_core`; this crate owns threads,
//! sockets and timing. The agent never imports the server crate; they share only
//! `lar_core::protocol`.

pub mod cli;
pub mod drivers;
pub mod error;
pub mod rt;
pub mod server_link;
pub mod session;
pub mod teleop_link;
