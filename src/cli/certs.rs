//! `etcnet certs --out DIR NAME=ADDRESS ...`: the credentials for nodes started by hand over
//! Zenoh with mutual TLS (`etcnet node ... --tls-ca --tls-cert --tls-key`).

use std::path::PathBuf;

use clap::Args;
use launch::certs::{self, Host};

use crate::cli::common::Failure;

#[derive(Args)]
pub struct CertsArgs {
    /// The directory to write into (made private if missing): ca.pem, and NAME.pem and NAME.key
    /// per host.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// A node's name and the address its peers connect to, e.g. plant=10.0.0.1 (an IP address
    /// or a DNS name: its certificate names it, and the peers check it).
    #[arg(value_name = "NAME=ADDRESS", required = true)]
    hosts: Vec<Host>,
}

pub fn main(args: CertsArgs) -> Result<(), Failure> {
    if !launch::ZENOH {
        return Err(Failure::input(anyhow::anyhow!(launch::NO_ZENOH)));
    }
    let written = certs::make(&args.out, &args.hosts).map_err(Failure::failed)?;
    for f in written {
        println!("wrote {}", f.display());
    }
    println!("the authority's private key was not kept: to add a host, make them all again");
    Ok(())
}
