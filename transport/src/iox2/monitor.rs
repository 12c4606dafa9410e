//! [`Monitor`]: a read-only look at one channel of a live run (what `etcnet topic echo` and
//! `etcnet topic hz` attach with).

use std::time::{Duration, Instant};

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe;

use super::{Error, MONITOR_DEPTH, MONITOR_PORT, Ports, RunScope, SERVICE_NAMESPACE, iox_err, wait_until};

/// How often a monitor looks at its queue. It has no wake-up listener: a publisher waits for
/// as many listeners as it has subscribers, and must not take a monitor's for a peer's.
pub const POLL: Duration = Duration::from_micros(250);

/// A subscriber on one service of a run, named [`MONITOR_PORT`] so that the run's publishers
/// neither wait for it nor ever wait on it (see the module documentation of [`super`]).
#[derive(Debug)]
pub struct Monitor {
    port: iceoryx2::port::subscriber::Subscriber<ipc::Service, [u8], ()>,
    data: publish_subscribe::PortFactory<ipc::Service, [u8], ()>,
    service: String,
    /// Last, so that it is dropped last.
    _ports: Ports,
}

impl Monitor {
    /// Attaches to service `etcnet/<service>` of `scope` once it exists and has a publisher,
    /// waiting at most `timeout` ([`Error::PeersMissing`]); `stop` ends the wait
    /// ([`Error::Stopped`]). It never creates the service.
    pub fn attach(
        scope: &RunScope,
        service: &str,
        timeout: Duration,
        stop: &dyn Fn() -> bool,
    ) -> Result<Self, Error> {
        let mut ports = Ports::open(scope, MONITOR_PORT)?;
        ports.set_service_settings(super::ServiceSettings::RUN);
        let full = format!("{SERVICE_NAMESPACE}/{service}");
        let mut data = None;
        let mut why = String::from("no such service");
        let found = wait_until(timeout, stop, || {
            if data.is_none() {
                match ports.data_service(&full).map(|b| b.open()) {
                    Ok(Ok(d)) => data = Some(d),
                    Ok(Err(e)) => why = format!("{e:?}"),
                    Err(e) => why = e.to_string(),
                }
            }
            data.as_ref().is_some_and(|d| d.dynamic_config().number_of_publishers() > 0)
        });
        match (found, data) {
            (Ok(()), Some(data)) => {
                let name = PortName::new(MONITOR_PORT).map_err(|e| iox_err("name port", MONITOR_PORT, e))?;
                let port = data
                    .subscriber_builder()
                    .name(&name)
                    .buffer_size(MONITOR_DEPTH)
                    .create()
                    .map_err(|e| iox_err("create subscriber", &full, e))?;
                port.update_connections().map_err(|e| iox_err("connect to publishers", &full, e))?;
                Ok(Self { port, data, service: full, _ports: ports })
            }
            (Err(Some(e)), _) => Err(e),
            (_, data) => Err(Error::PeersMissing {
                service: if data.is_some() { full } else { format!("{full} ({why})") },
                peers: "publishers",
                have: 0,
                want: 1,
                timeout,
            }),
        }
    }

    /// The service's name, `etcnet/<service>`.
    pub fn service(&self) -> &str {
        &self.service
    }

    /// Publishers connected to the service now: 0 once the run's publisher has left.
    pub fn publishers(&self) -> usize {
        self.data.dynamic_config().number_of_publishers()
    }

    /// The next queued frame, if any.
    pub fn try_recv(&mut self) -> Result<Option<Vec<u8>>, Error> {
        let sample = self.port.receive().map_err(|e| iox_err("receive", &self.service, e))?;
        Ok(sample.map(|s| s.payload().to_vec()))
    }

    /// The next frame, looking every [`POLL`] for at most `timeout`.
    pub fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<Vec<u8>>, Error> {
        let until = Instant::now() + timeout;
        loop {
            if let Some(frame) = self.try_recv()? {
                return Ok(Some(frame));
            }
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            std::thread::sleep(left.min(POLL));
        }
    }
}
