//! `udp` + `ati-netft`: the Appendix B/C robot bridge with the hand force taken from an ATI
//! Net F/T sensor over RDT instead of the controller's own wrench field (`agent run --driver
//! udp --controller … --ft ati:HOST[:PORT][,counts_per_force=…][,counts_per_torque=…]`).
//!
//! Per `read`: the sensor is drained first, then the bridge; the robot state is the bridge's
//! with `wrench` replaced by the sensor's newest record (sensor frame = task frame: mount the
//! sensor aligned with the task axes, or bias it there). Either side's fault is returned
//! (bridge first): a latched RDT status word comes back as [`DriverFault::SensorStatus`] on
//! every read until [`RobotDriver::clear_faults`] (the operator's reset), so the supervisor
//! trips and stays in the safe state; RDT sequence gaps are counted in
//! [`RobotDriver::force_sensor_stats`]. `safe_state` commands the bridge's safe state; the
//! sensor keeps streaming so the safety layer keeps watching.
//!
//! Must not own: safety decisions, control laws.

use std::net::{SocketAddr, ToSocketAddrs};
use std::time::Duration;

use lar_core::protocol::rdt::{self, RdtScale};

use super::ati_netft::{NetFtConfig, NetFtSensor, NetFtStats};
use super::udp::{BridgeStats, UdpBridgeConfig, UdpBridgeDriver};
use super::{DriverFault, ReadStatus, RobotDriver, RobotState, TorqueCommand};
use crate::error::AgentError;

/// A parsed `--ft` value: `ati:HOST[:PORT][,counts_per_force=X][,counts_per_torque=Y]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FtSpec {
    pub sensor: SocketAddr,
    pub scale: RdtScale,
}

impl FtSpec {
    /// ATI's factory default calibration counts (1 000 000 per N and per N·m) unless given;
    /// read the real ones from the sensor's web page. Errors name `ft` or `ft.<key>`.
    pub fn parse(text: &str) -> Result<Self, AgentError> {
        let Some(rest) = text.strip_prefix("ati:") else {
            return Err(AgentError::config(
                "ft",
                format!(
                    "expected `ati:HOST[:PORT][,counts_per_force=…,counts_per_torque=…]`, got `{text}`"
                ),
            ));
        };
        let mut parts = rest.split(',');
        let host = parts.next().unwrap_or_default().trim();
        if host.is_empty() {
            return Err(AgentError::config("ft", "missing sensor host"));
        }
        let with_port = if host.parse::<SocketAddr>().is_ok()
            || (host.contains(':') && !host.starts_with('['))
        {
            host.to_string()
        } else {
            format!("{host}:{}", rdt::PORT)
        };
        let sensor = with_port
            .to_socket_addrs()
            .map_err(|e| AgentError::config("ft", format!("`{with_port}`: {e}")))?
            .next()
            .ok_or_else(|| {
                AgentError::config("ft", format!("`{with_port}` resolves to nothing"))
            })?;
        let (mut cpf, mut cpt) = (1_000_000.0, 1_000_000.0);
        for kv in parts {
            let Some((k, v)) = kv.split_once('=') else {
                return Err(AgentError::config(
                    "ft",
                    format!("expected key=value, got `{kv}`"),
                ));
            };
            let (k, v) = (k.trim(), v.trim());
            let x: f64 = v
                .parse()
                .map_err(|e| AgentError::config(format!("ft.{k}"), format!("`{v}`: {e}")))?;
            match k {
                "counts_per_force" => cpf = x,
                "counts_per_torque" => cpt = x,
                other => {
                    return Err(AgentError::config(
                        "ft",
                        format!("unknown key `{other}` (counts_per_force, counts_per_torque)"),
                    ));
                }
            }
        }
        let scale = RdtScale::new(cpf, cpt).map_err(|e| AgentError::config("ft", e.to_string()))?;
        Ok(Self { sensor, scale })
    }
}

/// The bridge with its force from a Net F/T.
#[derive(Debug)]
pub struct UdpNetFtDriver {
    robot: UdpBridgeDriver,
    ft: NetFtSensor,
}

impl UdpNetFtDriver {
    /// Connect both sockets and start the sensor streaming. Errors name the field.
    pub fn connect(robot: UdpBridgeConfig, ft: NetFtConfig) -> Result<Self, AgentError> {
        let robot = UdpBridgeDriver::connect(robot)?;
        let ft = NetFtSensor::connect(ft)?;
        ft.start_streaming().map_err(|e| AgentError::io("ft", e))?;
        Ok(Self { robot, ft })
    }

    /// Bridge config + `--ft` spec, the sensor socket bound like the bridge's (any port).
    pub fn from_spec(
        robot: UdpBridgeConfig,
        spec: FtSpec,
        stale_after: Duration,
    ) -> Result<Self, AgentError> {
        let local = SocketAddr::new(robot.local.ip(), 0);
        let mut cfg = NetFtConfig::new(spec.sensor, local, spec.scale);
        cfg.stale_after = stale_after;
        Self::connect(robot, cfg)
    }

    pub fn bridge_stats(&self) -> BridgeStats {
        self.robot.stats()
    }

    pub fn sensor(&self) -> &NetFtSensor {
        &self.ft
    }

    /// Our address towards the robot controller.
    pub fn bridge_local_addr(&self) -> std::io::Result<SocketAddr> {
        self.robot.local_addr()
    }
}

impl RobotDriver for UdpNetFtDriver {
    fn name(&self) -> &'static str {
        "udp+ati-netft"
    }

    fn n_joints(&self) -> usize {
        self.robot.n_joints()
    }

    fn read(&mut self, now: Duration, state: &mut RobotState) -> Result<ReadStatus, DriverFault> {
        let ft = self.ft.poll(now);
        let status = self.robot.read(now, state)?;
        let sample = ft?;
        state.wrench = sample.wrench;
        state.has_wrench = true;
        Ok(status)
    }

    fn write(&mut self, now: Duration, command: &TorqueCommand) -> Result<(), DriverFault> {
        self.robot.write(now, command)
    }

    fn safe_state(&mut self, now: Duration) -> Result<(), DriverFault> {
        self.robot.safe_state(now)
    }

    fn clear_faults(&mut self) -> Result<(), DriverFault> {
        self.ft.clear_fault().map_err(DriverFault::from)
    }

    fn force_sensor_stats(&self) -> Option<NetFtStats> {
        Some(self.ft.stats())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_ft_specs_and_names_bad_fields() {
        let s = FtSpec::parse("ati:192.168.1.1").expect("host only");
        assert_eq!(s.sensor, "192.168.1.1:49152".parse().expect("addr"));
        assert_eq!(s.scale.counts_per_force(), 1_000_000.0);
        let s = FtSpec::parse("ati:127.0.0.1:5000,counts_per_force=1000,counts_per_torque=2000")
            .expect("full");
        assert_eq!(s.sensor.port(), 5000);
        assert_eq!(
            (s.scale.counts_per_force(), s.scale.counts_per_torque()),
            (1000.0, 2000.0)
        );
        assert_eq!(
            FtSpec::parse("netft:1.2.3.4").expect_err("kind").field(),
            Some("ft")
        );
        assert_eq!(
            FtSpec::parse("ati:1.2.3.4,counts_per_force=x")
                .expect_err("number")
                .field(),
            Some("ft.counts_per_force")
        );
        let e = FtSpec::parse("ati:1.2.3.4,counts_per_force=-1").expect_err("positive");
        assert!(e.to_string().contains("counts_per_force"), "{e}");
        assert!(FtSpec::parse("ati:1.2.3.4,gain=2").is_err());
    }
}
