//! Test hosts on one machine, made by a test and deleted when dropped (also when the test
//! fails): [`TwoHosts`], two network namespaces joined by a veth pair (10.231.<subnet>.1 and .2
//! /30), and [`Hosts`], any number of namespaces on one bridge in a "switch" namespace of its
//! own (10.231.<subnet>.1, .2, … /24), each host's link cut and restored on its own
//! ([`Hosts::set_link`]). Addresses are namespace-local; names carry the test's tag, so tests in
//! one process do not meet. [`in_namespace`] runs a closure inside a host (to scrape its
//! loopback metrics). [`TwoHosts::drop_incoming`] and [`TwoHosts::impair`] make a link drop
//! silently one way (nftables) or lose and delay packets (`tc netem`). Needs root, iproute2 and
//! nftables; without them a test fails with a message saying so.

use crate::{ChildGuard, Fleet};
use std::process::{Command, Stdio};

/// Runs `PROGRAM ARGS…` inside namespace `space`; its exit status and stderr.
fn run_in(space: &str, program: &str, args: &[&str]) -> (bool, String) {
    let out = Command::new("ip")
        .args(["netns", "exec", space, program])
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run `ip netns exec {space} {program}`: {e}"));
    (out.status.success(), String::from_utf8_lossy(&out.stderr).trim().to_string())
}

/// Runs `nft ARGS…` in `space`, panicking with its stderr (and what is needed) on failure.
fn nft(space: &str, args: &[&str]) {
    let (ok, stderr) = run_in(space, "nft", args);
    assert!(
        ok,
        "`nft {}` in {space} failed: {stderr} — partition tests need nftables",
        args.join(" ")
    );
}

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

/// How a [`TwoHosts`] link loses packets: `tc netem` where the kernel has it (delay and loss),
/// else nftables dropping that share of packets at random (loss only, no delay).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Impairment {
    Netem,
    NftLoss,
}

impl TwoHosts {
    /// Silently drops every packet `space` receives from the other host (no reset, no ICMP: a
    /// one-way partition), or stops dropping.
    pub fn drop_incoming(&self, space: &str, on: bool) {
        let other = if space == self.left { self.right_addr() } else { self.left_addr() };
        if on {
            nft(space, &["add", "table", "inet", "pfcut"]);
            nft(space, &["add chain inet pfcut in { type filter hook input priority 0; }"]);
            nft(space, &["add", "rule", "inet", "pfcut", "in", "ip", "saddr", &other, "drop"]);
        } else {
            nft(space, &["delete", "table", "inet", "pfcut"]);
        }
    }

    /// Makes `space`'s outgoing link lose `loss_percent` of its packets and (with netem) delay
    /// each by `delay_ms`; returns which way it did. `None` restores the link.
    pub fn impair(&self, space: &str, delay_and_loss: Option<(u32, u32)>) -> Impairment {
        let dev = if space == self.left { self.veth(true) } else { self.veth(false) };
        let netem = |args: &[&str]| run_in(space, "tc", args);
        let Some((delay_ms, loss)) = delay_and_loss else {
            let _ = netem(&["qdisc", "del", "dev", &dev, "root"]);
            let _ = run_in(space, "nft", &["delete", "table", "inet", "pfloss"]);
            return Impairment::Netem;
        };
        let (delay, loss_arg) = (format!("{delay_ms}ms"), format!("{loss}%"));
        let (ok, stderr) = netem(&[
            "qdisc", "add", "dev", &dev, "root", "netem", "delay", &delay, "loss", &loss_arg,
        ]);
        if ok {
            return Impairment::Netem;
        }
        eprintln!("tc netem unavailable here ({stderr}); losing {loss}% with nftables, no delay");
        nft(space, &["add", "table", "inet", "pfloss"]);
        nft(space, &["add chain inet pfloss out { type filter hook output priority 0; }"]);
        let rule =
            format!("add rule inet pfloss out oifname {dev} numgen random mod 100 < {loss} drop");
        nft(space, &[&rule]);
        Impairment::NftLoss
    }

    /// The right host's address.
    pub fn right_addr(&self) -> String {
        format!("10.231.{}.2", self.subnet)
    }

    fn veth(&self, left: bool) -> String {
        let tag = self.left.strip_suffix('l').unwrap_or(&self.left);
        format!("{tag}{}", if left { "vl" } else { "vr" })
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

/// Hosts `<tag>h0`, `<tag>h1`, … on a bridge in namespace `<tag>sw`; host i is
/// 10.231.<subnet>.(i + 1)/24 on its link `<tag>v<i>`.
pub struct Hosts {
    tag: String,
    names: Vec<String>,
    switch: String,
    subnet: u8,
}

impl Hosts {
    /// Makes `count` hosts and the switch (tag: a few characters, interface names are short).
    pub fn create(tag: &str, subnet: u8, count: usize) -> Self {
        let switch = format!("{tag}sw");
        let names = (0..count).map(|i| format!("{tag}h{i}")).collect();
        // Made before the namespaces, so a failure below still deletes what exists.
        let hosts = Self { tag: tag.to_string(), names, switch, subnet };
        ip(&["netns", "add", &hosts.switch]);
        let bridge = format!("{tag}br");
        ip(&["-n", &hosts.switch, "link", "add", &bridge, "type", "bridge"]);
        ip(&["-n", &hosts.switch, "link", "set", &bridge, "up"]);
        for (i, space) in hosts.names.iter().enumerate() {
            ip(&["netns", "add", space]);
            let (dev, port) = (hosts.dev(i), format!("{tag}p{i}"));
            ip(&["link", "add", &dev, "type", "veth", "peer", "name", &port]);
            ip(&["link", "set", &dev, "netns", space]);
            ip(&["link", "set", &port, "netns", &hosts.switch]);
            ip(&["-n", &hosts.switch, "link", "set", &port, "master", &bridge]);
            ip(&["-n", &hosts.switch, "link", "set", &port, "up"]);
            ip(&["-n", space, "addr", "add", &format!("{}/24", hosts.addr(i)), "dev", &dev]);
            ip(&["-n", space, "link", "set", &dev, "up"]);
            ip(&["-n", space, "link", "set", "lo", "up"]);
        }
        hosts
    }

    /// Host i's namespace.
    pub fn name(&self, i: usize) -> &str {
        &self.names[i]
    }

    /// Host i's address.
    pub fn addr(&self, i: usize) -> String {
        format!("10.231.{}.{}", self.subnet, i + 1)
    }

    /// Host i's link (inside its namespace).
    fn dev(&self, i: usize) -> String {
        format!("{}v{i}", self.tag)
    }

    /// Takes host i's link down (a partition: it reaches no other host) or up again.
    pub fn set_link(&self, i: usize, up: bool) {
        let state = if up { "up" } else { "down" };
        ip(&["-n", &self.names[i], "link", "set", &self.dev(i), state]);
    }

    /// Starts `pickfleet ARGS…` on host i with its stderr collected ([`Fleet`]).
    pub fn pickfleet(&self, i: usize, args: &[String]) -> Fleet {
        let mut command = Command::new("ip");
        command.args(["netns", "exec", &self.names[i]]).arg(crate::pickfleet_bin()).args(args);
        Fleet::spawn(command)
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for space in self.names.iter().chain([&self.switch]) {
            let _ = Command::new("ip").args(["netns", "del", space]).status();
        }
    }
}

/// Runs `f` on a thread inside namespace `space` (its sockets are that host's).
pub fn in_namespace<T: Send + 'static>(space: &str, f: impl FnOnce() -> T + Send + 'static) -> T {
    use std::os::fd::AsRawFd;
    let path = format!("/run/netns/{space}");
    std::thread::spawn(move || {
        let file = std::fs::File::open(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        // SAFETY: setns(2) with an open namespace file; it changes only this thread's namespace.
        let done = unsafe { libc::setns(file.as_raw_fd(), libc::CLONE_NEWNET) };
        assert_eq!(done, 0, "setns {path}: {}", std::io::Error::last_os_error());
        f()
    })
    .join()
    .expect("namespace thread")
}

/// [`crate::scrape`] of `http://127.0.0.1:PORT/metrics` on host `space`.
pub fn scrape_in(space: &str, port: u16, name: &str) -> f64 {
    let (url, name) = (format!("http://127.0.0.1:{port}/metrics"), name.to_string());
    in_namespace(space, move || crate::scrape(&url, &name))
}
