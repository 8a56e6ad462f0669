//! A Net F/T box's web server, as far as drivers use it: its configuration page
//! (`/netftapi2.xml`, with or without `?index=N`; a box of one configuration), 404 for anything
//! else or while no page is set. For the fake Net F/T and the simulator's box.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::calibration::Calibration;

/// A running web server; stops when dropped.
#[derive(Debug)]
pub struct WebPage {
    addr: SocketAddr,
    calibration: Arc<Mutex<Option<Calibration>>>,
    pages: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl WebPage {
    /// Listens on `bind` (port 0: any free port) and serves `calibration`'s page.
    pub fn start(bind: SocketAddr, calibration: Calibration) -> std::io::Result<Self> {
        let server = tiny_http::Server::http(bind).map_err(|e| {
            std::io::Error::new(std::io::ErrorKind::AddrNotAvailable, format!("{bind}: {e}"))
        })?;
        let addr = server
            .server_addr()
            .to_ip()
            .ok_or_else(|| std::io::Error::other("the web server is not on an IP address"))?;
        let calibration = Arc::new(Mutex::new(Some(calibration)));
        let pages = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (calibration, pages, stop) = (calibration.clone(), pages.clone(), stop.clone());
            std::thread::Builder::new()
                .name("netft-web".into())
                .spawn(move || serve(&server, &calibration, &pages, &stop))?
        };
        Ok(Self { addr, calibration, pages, stop, thread: Some(thread) })
    }

    /// Where it listens.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The configuration served from now on; `None`: 404, as a box whose web server is off.
    pub fn set(&self, calibration: Option<Calibration>) {
        *self.calibration.lock().unwrap_or_else(PoisonError::into_inner) = calibration;
    }

    /// Pages served.
    pub fn served(&self) -> u64 {
        self.pages.load(Ordering::Relaxed)
    }
}

impl Drop for WebPage {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn serve(
    server: &tiny_http::Server,
    calibration: &Mutex<Option<Calibration>>,
    pages: &AtomicU64,
    stop: &AtomicBool,
) {
    while !stop.load(Ordering::Relaxed) {
        let request = match server.recv_timeout(Duration::from_millis(50)) {
            Ok(Some(request)) => request,
            Ok(None) => continue,
            Err(_) => return,
        };
        let path = request.url().split('?').next().unwrap_or_default();
        let page = match (request.method(), path) {
            (tiny_http::Method::Get, "/netftapi2.xml") => calibration
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .as_ref()
                .map(Calibration::to_xml),
            _ => None,
        };
        let response = match page {
            Some(xml) => {
                pages.fetch_add(1, Ordering::Relaxed);
                let content_type = tiny_http::Header::from_bytes("Content-Type", "text/xml")
                    .unwrap_or_else(|()| unreachable!("a valid header"));
                tiny_http::Response::from_string(xml).with_header(content_type)
            }
            None => tiny_http::Response::from_string("not found").with_status_code(404),
        };
        let _ = request.respond(response);
    }
}
