//! Which stored tool a device name stands for, and the device names of the
//! replies (`--igtl-map DEVICE=TOOL[,CORR,ERR]`).
//!
//! A device without a map entry is the stored tool of its own name, and its
//! replies are `<device>Corr` and `<device>Err`. The header holds at most
//! [`DEVICE_NAME_SIZE`] bytes of device name, so a device whose reply names
//! would be longer needs them given in its map entry; frames of an unmapped
//! over-long device are refused with a STATUS that says so.

use crate::igtl::DEVICE_NAME_SIZE;
use std::collections::HashMap;
use std::str::FromStr;

/// Suffix of the corrected pose's device name.
pub const CORR_SUFFIX: &str = "Corr";
/// Suffix of the predicted error's device name.
pub const ERR_SUFFIX: &str = "Err";

/// One `--igtl-map` entry: `DEVICE=TOOL` or `DEVICE=TOOL,CORR,ERR`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeviceMap {
    /// The device name the frames carry.
    pub device: String,
    /// The stored tool it is.
    pub tool: String,
    /// Device names of the replies (corrected pose, error), when given.
    pub replies: Option<(String, String)>,
}

impl FromStr for DeviceMap {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        let usage = || format!("{text:?}: expected DEVICE=TOOL or DEVICE=TOOL,CORR_NAME,ERR_NAME");
        let (device, rest) = text.split_once('=').ok_or_else(usage)?;
        let parts: Vec<&str> = rest.split(',').collect();
        let (tool, replies) = match parts.as_slice() {
            [tool] => (*tool, None),
            [tool, corr, err] => (*tool, Some((corr.to_string(), err.to_string()))),
            _ => return Err(usage()),
        };
        if device.is_empty() || tool.is_empty() {
            return Err(usage());
        }
        Ok(DeviceMap { device: device.to_string(), tool: tool.to_string(), replies })
    }
}

/// Where a device's frames go.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Route {
    /// The stored tool.
    pub tool: String,
    /// Device name of the corrected pose (TRANSFORM).
    pub corr: String,
    /// Device name of the predicted error (POINT, and STRING on request).
    pub err: String,
    /// Whether a map entry named the device (else it is taken for the tool of its name).
    pub mapped: bool,
}

/// Why a device has no route.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "device name {device:?} is {len} bytes: its replies {device}{CORR_SUFFIX} and {device}{ERR_SUFFIX} would not fit \
     the header's {DEVICE_NAME_SIZE}; map it with --igtl-map {device}=TOOL,CORR_NAME,ERR_NAME"
)]
pub struct TooLong {
    /// The device name.
    pub device: String,
    /// Its length in bytes.
    pub len: usize,
}

/// The device map, checked.
#[derive(Debug, Clone, Default)]
pub struct Devices {
    routes: HashMap<String, Route>,
}

impl Devices {
    /// Checks the entries: each device once, every name within the header's
    /// [`DEVICE_NAME_SIZE`] bytes, reply names that are no device of the map.
    pub fn new(entries: &[DeviceMap]) -> Result<Self, String> {
        let mut routes = HashMap::new();
        for e in entries {
            let (corr, err) = match &e.replies {
                Some((corr, err)) => (corr.clone(), err.clone()),
                None => match implicit_replies(&e.device) {
                    Ok(names) => names,
                    Err(e) => return Err(e.to_string()),
                },
            };
            for (what, name) in [("device", &e.device), ("reply name", &corr), ("reply name", &err)] {
                if name.is_empty() || name.len() > DEVICE_NAME_SIZE || name.contains('\0') {
                    return Err(format!(
                        "--igtl-map {}: {what} {name:?} must be 1 to {DEVICE_NAME_SIZE} bytes, without NUL",
                        e.device
                    ));
                }
            }
            if corr == err {
                return Err(format!("--igtl-map {}: the two reply names are both {corr:?}", e.device));
            }
            let route = Route { tool: e.tool.clone(), corr, err, mapped: true };
            if routes.insert(e.device.clone(), route).is_some() {
                return Err(format!("--igtl-map: device {:?} is mapped twice", e.device));
            }
        }
        for (device, route) in &routes {
            for reply in [&route.corr, &route.err] {
                if routes.contains_key(reply) {
                    return Err(format!("--igtl-map {device}: reply name {reply:?} is a mapped device"));
                }
            }
        }
        Ok(Devices { routes })
    }

    /// The route of `device`: its map entry, else the tool of its name.
    pub fn route(&self, device: &str) -> Result<Route, TooLong> {
        if let Some(route) = self.routes.get(device) {
            return Ok(route.clone());
        }
        let (corr, err) = implicit_replies(device)?;
        Ok(Route { tool: device.to_string(), corr, err, mapped: false })
    }

    /// The tools the map names (checked to exist at start-up).
    pub fn tools(&self) -> impl Iterator<Item = &str> {
        self.routes.values().map(|r| r.tool.as_str())
    }
}

fn implicit_replies(device: &str) -> Result<(String, String), TooLong> {
    if device.len() + CORR_SUFFIX.len().max(ERR_SUFFIX.len()) > DEVICE_NAME_SIZE {
        return Err(TooLong { device: device.to_string(), len: device.len() });
    }
    Ok((format!("{device}{CORR_SUFFIX}"), format!("{device}{ERR_SUFFIX}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entries_parse_in_both_forms() {
        let m: DeviceMap = "Stylus=standard-pointer".parse().unwrap();
        assert_eq!(m, DeviceMap { device: "Stylus".into(), tool: "standard-pointer".into(), replies: None });
        let m: DeviceMap = "ReferenceToTracker=composite,RefCorr,RefErr".parse().unwrap();
        assert_eq!(m.replies, Some(("RefCorr".into(), "RefErr".into())));
        for bad in ["Stylus", "=tool", "Stylus=", "a=b,c", "a=b,c,d,e"] {
            assert!(bad.parse::<DeviceMap>().is_err(), "{bad}");
        }
    }

    #[test]
    fn unmapped_devices_are_tools_of_their_name() {
        let d = Devices::new(&[]).unwrap();
        let r = d.route("StylusToTracker").unwrap();
        assert_eq!(
            (r.tool.as_str(), r.corr.as_str(), r.err.as_str()),
            ("StylusToTracker", "StylusToTrackerCorr", "StylusToTrackerErr")
        );
        assert!(!r.mapped);
        let err = d.route("ReferenceToTracker").unwrap_err();
        assert_eq!(err.len, 18);
        assert!(err.to_string().contains("--igtl-map ReferenceToTracker=TOOL,CORR_NAME,ERR_NAME"), "{err}");
    }

    #[test]
    fn over_long_devices_need_explicit_reply_names() {
        let long = "ReferenceToTracker=composite".parse::<DeviceMap>().unwrap();
        assert!(Devices::new(&[long]).unwrap_err().contains("CORR_NAME"));
        let named = "ReferenceToTracker=composite,RefCorr,RefErr".parse::<DeviceMap>().unwrap();
        let d = Devices::new(&[named]).unwrap();
        let r = d.route("ReferenceToTracker").unwrap();
        assert_eq!(
            (r.tool.as_str(), r.corr.as_str(), r.err.as_str(), r.mapped),
            ("composite", "RefCorr", "RefErr", true)
        );
        let too_long = "Ref=composite,ThisReplyNameIsTooLong1,RefErr".parse::<DeviceMap>().unwrap();
        assert!(Devices::new(&[too_long]).unwrap_err().contains("1 to 20 bytes"));
    }

    #[test]
    fn the_map_is_consistent() {
        let twice = ["A=t".parse().unwrap(), "A=u".parse().unwrap()];
        assert!(Devices::new(&twice).unwrap_err().contains("twice"));
        let same = ["A=t,X,X".parse().unwrap()];
        assert!(Devices::new(&same).unwrap_err().contains("both"));
        let clash = ["A=t,B,AErr".parse().unwrap(), "B=u".parse().unwrap()];
        assert!(Devices::new(&clash).unwrap_err().contains("is a mapped device"));
    }
}
