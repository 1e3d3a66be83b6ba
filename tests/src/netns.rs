//! Test hosts on one machine: two network namespaces joined by a veth pair, made by a test and
//! deleted when dropped (also when the test fails). Addresses are namespace-local
//! (10.231.<subnet>.1 and .2 /30). Needs root and iproute2; without them a test fails with a
//! message saying so.

use crate::ChildGuard;
use std::process::{Command, Stdio};

/// Runs `ip ARGS…`, panicking with its stderr on failure.
pub fn ip(args: &[&str]) {
    let out = Command::new("ip")
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run `ip` (iproute2 is needed for netns tests): {e}"));
    assert!(
        out.status.success(),
        "`ip {}` failed ({}): {} — netns tests need root and iproute2",
        args.join(" "),
        out.status,
        String::from_utf8_lossy(&out.stderr).trim()
    );
}

/// Two namespaces, `left` (10.231.subnet.1) and `right` (10.231.subnet.2), and a veth pair.
pub struct TwoHosts {
    pub left: String,
    pub right: String,
    pub subnet: u8,
}

impl TwoHosts {
    /// Makes `<tag>l` and `<tag>r` (tag: a few characters, interface names are short).
    pub fn create(tag: &str, subnet: u8) -> Self {
        let hosts = Self { left: format!("{tag}l"), right: format!("{tag}r"), subnet };
        ip(&["netns", "add", &hosts.left]);
        ip(&["netns", "add", &hosts.right]);
        let (veth_l, veth_r) = (format!("{tag}vl"), format!("{tag}vr"));
        ip(&["link", "add", &veth_l, "type", "veth", "peer", "name", &veth_r]);
        ip(&["link", "set", &veth_l, "netns", &hosts.left]);
        ip(&["link", "set", &veth_r, "netns", &hosts.right]);
        ip(&["-n", &hosts.left, "addr", "add", &format!("10.231.{subnet}.1/30"), "dev", &veth_l]);
        ip(&["-n", &hosts.right, "addr", "add", &format!("10.231.{subnet}.2/30"), "dev", &veth_r]);
        for (space, dev) in [(&hosts.left, &veth_l), (&hosts.right, &veth_r)] {
            ip(&["-n", space, "link", "set", dev, "up"]);
            ip(&["-n", space, "link", "set", "lo", "up"]);
        }
        hosts
    }

    /// The left host's address.
    pub fn left_addr(&self) -> String {
        format!("10.231.{}.1", self.subnet)
    }

    /// Starts `program args…` inside namespace `space`, stdout and stderr piped.
    pub fn spawn(&self, space: &str, program: &std::path::Path, args: &[String]) -> ChildGuard {
        let mut command = Command::new("ip");
        command
            .args(["netns", "exec", space])
            .arg(program)
            .args(args)
            .current_dir(crate::repo_root())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        ChildGuard::spawn(&mut command).expect("spawn a process in a namespace")
    }
}

impl Drop for TwoHosts {
    fn drop(&mut self) {
        // Deleting a namespace deletes the veth end inside it (and so the pair).
        for space in [&self.left, &self.right] {
            let _ = Command::new("ip").args(["netns", "del", space]).status();
        }
    }
}
