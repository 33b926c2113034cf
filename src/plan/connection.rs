//! The cell-connection file (`softcut run PLAN --cell CELL`, `softcut sim-cell CELL`): where
//! softcut reaches the cell's devices, how long it waits for them, and, for a simulated cell,
//! the world `sim-cell` simulates.
//!
//! It says nothing about the cell's geometry (that is the plan's cell calibration): one file per
//! way of reaching a cell, e.g. `calibrations/lab.yaml` for the real arms and
//! `calibrations/sim-cell.yaml` for `softcut sim-cell` on loopback. An address left out falls
//! back on the cell calibration's `network` section.
//!
//! Addresses are IP:port (no host names: resolving one could block before the first cycle).
#![allow(non_snake_case)]

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use schemars::JsonSchema;
use serde::Deserialize;

use super::raw::{Time, Version};
use super::Sink;

/// One KUKA FRI link.
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FriLinkFile {
    /// Local address softcut binds; the KRC's FRI configuration sends its datagrams here (IP:port).
    pub listen: String,
    /// The KRC's address (IP:port): only its datagrams are accepted, answers go there. Default:
    /// the cell calibration's `network` entry.
    #[serde(default)]
    pub krc: Option<String>,
}

/// The ATI Net F/T link.
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NetFtLinkFile {
    /// Local address softcut binds for the RDT stream (IP:port; port 0: any free port).
    pub listen: String,
    /// The sensor box (IP:port, RDT port 49152). Default: the cell calibration's `network.netft`.
    #[serde(default)]
    pub sensor: Option<String>,
}

/// How long softcut waits for the devices.
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TimeoutsFile {
    /// Silence of an FRI link that is a lost link (default 10 ms: ten cycles).
    #[serde(default)]
    pub fri: Option<Time>,
    /// Silence of the Net F/T stream that is a lost sensor (default 20 ms).
    #[serde(default)]
    pub netft: Option<Time>,
    /// Longest wait for both KRCs in command mode at quality PERFECT and the sensor streaming
    /// (default 30 s).
    #[serde(default)]
    pub connect: Option<Time>,
}

/// What `softcut sim-cell` simulates behind the protocols.
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SimulatedFile {
    /// A cut plan whose object (block, material, markers, placement) and calibrations are the
    /// simulated world (relative to this file).
    pub world: String,
    /// Seed of the simulated world's noise and model mismatch (default 1).
    #[serde(default)]
    pub seed: Option<u64>,
    /// Largest wait of a lock-step cycle for an answer before it counts as missed (default 1 s).
    #[serde(default)]
    pub answer_timeout: Option<Time>,
}

/// A cell-connection file.
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
#[schemars(title = "softcut cell connection")]
pub struct ConnectionFile {
    /// Format version of this file: 1.
    pub version: Version,
    /// The cutter's KRC (FRI, joint position mode).
    pub cutter_fri: FriLinkFile,
    /// The puller's KRC (FRI, Cartesian impedance mode).
    pub puller_fri: FriLinkFile,
    /// The force sensor (RDT over UDP).
    pub netft: NetFtLinkFile,
    /// The camera, overriding the camera calibration's source: a device index, a video file, a
    /// URL, or `softcut-sim://IP:PORT` (the simulated cell's camera stream).
    #[serde(default)]
    pub camera: Option<super::raw::CameraSourceFile>,
    /// How long each link may stay silent before it counts as lost (defaults: FRI 10 ms,
    /// Net F/T 20 ms, connecting 30 s).
    #[serde(default)]
    pub timeouts: Option<TimeoutsFile>,
    /// Present in a file that `softcut sim-cell` serves.
    #[serde(default)]
    pub simulated: Option<SimulatedFile>,
}

/// One FRI link, resolved.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FriLinkAddrs {
    pub listen: SocketAddr,
    pub krc: Option<SocketAddr>,
}

/// The simulated world of a `sim-cell` file.
#[derive(Debug, Clone, PartialEq)]
pub struct Simulated {
    /// The plan whose object and calibrations are simulated (resolved against the file).
    pub world: PathBuf,
    pub seed: u64,
    pub answer_timeout_s: f64,
}

/// A cell-connection file, checked, SI.
#[derive(Debug, Clone, PartialEq)]
pub struct Connection {
    pub file: PathBuf,
    pub cutter: FriLinkAddrs,
    pub puller: FriLinkAddrs,
    pub netft_listen: SocketAddr,
    pub netft_sensor: Option<SocketAddr>,
    /// Overrides the camera calibration's `source` when given.
    pub camera: Option<super::model::CameraSource>,
    pub fri_timeout_s: f64,
    pub netft_timeout_s: f64,
    pub connect_timeout_s: f64,
    pub simulated: Option<Simulated>,
}

impl Connection {
    /// The KRC addresses and the sensor's, where the file leaves them out, from the cell
    /// calibration's `network` section; an address there that is not IP:port is an error.
    pub fn with_defaults(
        mut self,
        network: &super::model::CellCalibration,
    ) -> Result<Connection, String> {
        let parse = |field: &str, a: &str| {
            a.parse::<SocketAddr>().map_err(|_| {
                format!(
                    "the cell calibration's network.{field} `{a}` is not an IP:port address, and {} gives none",
                    self.file.display()
                )
            })
        };
        if self.cutter.krc.is_none() {
            self.cutter.krc = Some(parse("cutter_fri", &network.cutter_fri)?);
        }
        if self.puller.krc.is_none() {
            self.puller.krc = Some(parse("puller_fri", &network.puller_fri)?);
        }
        if self.netft_sensor.is_none() {
            self.netft_sensor = Some(parse("netft", &network.netft)?);
        }
        Ok(self)
    }
}

fn addr(s: &mut Sink, path: &str, a: &str) -> Option<SocketAddr> {
    match a.parse::<SocketAddr>() {
        Ok(v) => Some(v),
        Err(_) => {
            s.error(
                path,
                format!("`{a}` is not an IP:port address"),
                "write e.g. \"192.168.0.10:49938\" or \"127.0.0.1:49938\" (host names are not resolved)",
            );
            None
        }
    }
}

const UNSPEC: SocketAddr = SocketAddr::V4(std::net::SocketAddrV4::new(
    std::net::Ipv4Addr::UNSPECIFIED,
    0,
));

/// The structural file into the model (the bounds table checked the durations).
pub(crate) fn check(s: &mut Sink, c: &ConnectionFile) -> Connection {
    let link = |s: &mut Sink, name: &str, l: &FriLinkFile| FriLinkAddrs {
        listen: addr(s, &format!("{name}.listen"), &l.listen).unwrap_or(UNSPEC),
        krc: l
            .krc
            .as_deref()
            .and_then(|k| addr(s, &format!("{name}.krc"), k)),
    };
    let cutter = link(s, "cutter_fri", &c.cutter_fri);
    let puller = link(s, "puller_fri", &c.puller_fri);
    let netft_listen = addr(s, "netft.listen", &c.netft.listen).unwrap_or(UNSPEC);
    let netft_sensor = c
        .netft
        .sensor
        .as_deref()
        .and_then(|a| addr(s, "netft.sensor", a));
    if cutter.listen == puller.listen && cutter.listen.port() != 0 {
        s.error(
            "puller_fri.listen",
            format!(
                "both FRI links listen on {}: each KRC needs its own port",
                cutter.listen
            ),
            "give the puller another port, e.g. the cutter's + 1",
        );
    }
    let t = c.timeouts.as_ref();
    let secs = |v: Option<Time>, default: f64| v.map(|t| t.0).unwrap_or(default);
    Connection {
        file: PathBuf::new(),
        cutter,
        puller,
        netft_listen,
        netft_sensor,
        camera: c
            .camera
            .as_ref()
            .map(|raw| super::rules::camera_source(s, "camera", raw)),
        fri_timeout_s: secs(t.and_then(|t| t.fri), 0.010),
        netft_timeout_s: secs(t.and_then(|t| t.netft), 0.020),
        connect_timeout_s: secs(t.and_then(|t| t.connect), 30.0),
        simulated: c.simulated.as_ref().map(|m| Simulated {
            world: PathBuf::from(&m.world),
            seed: m.seed.unwrap_or(1),
            answer_timeout_s: secs(m.answer_timeout, 1.0),
        }),
    }
}

/// Resolves the paths of a checked connection against the file's directory.
pub(crate) fn resolved(mut c: Connection, path: &Path) -> Connection {
    let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
    c.file = path.to_path_buf();
    if let Some(m) = c.simulated.as_mut() {
        m.world = base.join(&m.world);
    }
    c
}

/// Load a cell-connection file (read once, bounded, like every softcut file): the model and the
/// file as read (for the recording), or every diagnostic, located.
pub fn load(path: &Path) -> Result<(Connection, super::SourceFile), Vec<super::Diagnostic>> {
    super::semantic::load_connection(path)
}
