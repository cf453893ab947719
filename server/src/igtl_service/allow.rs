//! The client addresses an OpenIGTLink listener accepts. The protocol has
//! no authentication, so a listener on a non-loopback address needs
//! `--igtl-allow-remote` and an allow-list (`--igtl-allow ADDRESS[/PREFIX]`);
//! loopback clients are always accepted.

use std::net::IpAddr;
use std::str::FromStr;

/// An address or a network (`192.168.1.0/24`, `fd00::/8`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AllowRule {
    network: IpAddr,
    prefix: u8,
}

impl FromStr for AllowRule {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        let bad = || format!("{text:?} is not an IP address or ADDRESS/PREFIX network");
        let (address, prefix) = match text.split_once('/') {
            Some((a, p)) => (a, Some(p)),
            None => (text, None),
        };
        let network: IpAddr = address.parse().map_err(|_| bad())?;
        let bits = if network.is_ipv4() { 32 } else { 128 };
        let prefix = match prefix {
            None => bits,
            Some(p) => p.parse::<u8>().ok().filter(|p| *p <= bits).ok_or_else(bad)?,
        };
        Ok(AllowRule { network: network.to_canonical(), prefix })
    }
}

impl AllowRule {
    /// Whether `ip` (an IPv4-mapped IPv6 address counts as IPv4) lies in the rule's network.
    pub fn allows(&self, ip: IpAddr) -> bool {
        let masked = |a: u128, bits: u32| if self.prefix == 0 { 0 } else { a >> (bits - u32::from(self.prefix)) };
        match (self.network, ip.to_canonical()) {
            (IpAddr::V4(n), IpAddr::V4(a)) => masked(u32::from(n).into(), 32) == masked(u32::from(a).into(), 32),
            (IpAddr::V6(n), IpAddr::V6(a)) => masked(u128::from(n), 128) == masked(u128::from(a), 128),
            _ => false,
        }
    }
}

impl std::fmt::Display for AllowRule {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.network, self.prefix)
    }
}

/// Whether a client at `ip` may connect: loopback always, others when a rule allows them.
pub fn admits(rules: &[AllowRule], ip: IpAddr) -> bool {
    ip.to_canonical().is_loopback() || rules.iter().any(|r| r.allows(ip))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ip(s: &str) -> IpAddr {
        s.parse().unwrap()
    }

    #[test]
    fn networks_and_single_addresses() {
        let net: AllowRule = "192.168.1.0/24".parse().unwrap();
        assert!(net.allows(ip("192.168.1.77")));
        assert!(net.allows(ip("::ffff:192.168.1.77")), "IPv4-mapped");
        assert!(!net.allows(ip("192.168.2.1")));
        assert!(!net.allows(ip("fd00::1")));
        let one: AllowRule = "10.0.0.5".parse().unwrap();
        assert!(one.allows(ip("10.0.0.5")) && !one.allows(ip("10.0.0.6")));
        let any: AllowRule = "0.0.0.0/0".parse().unwrap();
        assert!(any.allows(ip("8.8.8.8")));
        let v6: AllowRule = "fd00::/8".parse().unwrap();
        assert!(v6.allows(ip("fd12::1")) && !v6.allows(ip("fe80::1")));
        for bad in ["", "10.0.0.0/33", "10.0.0", "fd00::/129", "x/8"] {
            assert!(bad.parse::<AllowRule>().is_err(), "{bad}");
        }
    }

    #[test]
    fn loopback_is_always_admitted() {
        assert!(admits(&[], ip("127.0.0.1")) && admits(&[], ip("::1")) && admits(&[], ip("::ffff:127.0.0.1")));
        assert!(!admits(&[], ip("192.168.1.1")));
        assert!(admits(&["192.168.1.1".parse().unwrap()], ip("192.168.1.1")));
    }
}
