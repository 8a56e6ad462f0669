//! The catalogue: every service of the cell, its name, messaging pattern, payload and QoS.
//!
//! This is the only place that names a service or chooses its settings. Every process opens its
//! ports through these constants ([`crate::port`]), so no two processes can open one service
//! with different settings (iceoryx2 would refuse the second, and the error would name it).
//!
//! Every publish-subscribe service has a paired event service of the same name: a sender
//! notifies it after each sample, so a reader can sleep until data arrives instead of polling.
//! Request-response services have two paired event services, `<name>` for requests (the server
//! sleeps on it) and `<name>/reply` for replies (clients sleep on it).

use core::marker::PhantomData;

use iceoryx2::prelude::ZeroCopySend;

use crate::msg::{
    BeltRequest, BeltState, CellState, CloudHeader, ControllerReply, ControllerRequest,
    ControllerStatus, DeviceReply, DeviceRequest, DriveStatus, Heartbeat, InspectionResult,
    InspectorReply, InspectorRequest, IoRequest, IoState, JointCommand, JointState,
    MAX_CLOUD_POINTS, MAX_WAYPOINTS, ModelerReply, ModelerRequest, ObjectModel, PlannerReply,
    PlannerRequest, Point, ScannerReply, ScannerRequest, SensorStatus, SimRequest, SupervisorReply,
    SupervisorRequest, TrajectoryHeader, Waypoint, WrenchSample,
};

/// Quality of service of a publish-subscribe service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PubSubQos {
    /// Most publishers at once (2 lets a restarted publisher come up while the dead one's
    /// resources are being cleaned).
    pub max_publishers: usize,
    /// Most subscribers at once.
    pub max_subscribers: usize,
    /// Most nodes (processes) that may open the service at once.
    pub max_nodes: usize,
    /// Samples a late subscriber receives from each publisher's past.
    pub history_size: usize,
    /// Largest receive buffer a subscriber may ask for (each subscriber chooses its own up to
    /// this; the publisher's shared memory is sized for it).
    pub subscriber_max_buffer_size: usize,
    /// Samples a subscriber may hold at once.
    pub subscriber_max_borrowed_samples: usize,
    /// When a subscriber's buffer is full: `true` drops its oldest sample (the reader sees a
    /// sequence gap), `false` makes the publisher wait (never used for streams that must keep
    /// their rate).
    pub safe_overflow: bool,
    /// Elements of the largest slice (1 for non-slice payloads). Allocated statically when the
    /// publisher is created, so a loan never fails at run time.
    pub max_slice_len: usize,
}

/// Quality of service of a request-response service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RpcQos {
    /// Most clients at once (the supervisor, the introspection tool, a test).
    pub max_clients: usize,
    /// Most servers at once (2: a restarted server while the dead one is being cleaned).
    pub max_servers: usize,
    /// Most nodes that may open the service at once.
    pub max_nodes: usize,
    /// Requests one client may have in flight.
    pub max_active_requests_per_client: usize,
    /// Replies buffered per request.
    pub max_response_buffer_size: usize,
}

/// The 1 kHz streams: joint state, joint command, wrench, controller status. A subscriber that
/// plots asks for a buffer of one second; the recorder for the largest, 8 s of real time and
/// 170 ms of a lockstep cell at 48×, so that it keeps up with a cell at full speed; the
/// controller asks for a small one.
pub const STREAM_QOS: PubSubQos = PubSubQos {
    max_publishers: 2,
    max_subscribers: 8,
    max_nodes: 16,
    history_size: 1,
    subscriber_max_buffer_size: 8192,
    subscriber_max_borrowed_samples: 4,
    safe_overflow: true,
    max_slice_len: 1,
};

/// Point clouds, up to [`MAX_CLOUD_POINTS`] points. A history of two: an inspector started
/// again (it died or hung while a face was sanded) still gets the face's before- and after-scan,
/// the last two captures.
pub const CLOUD_QOS: PubSubQos = PubSubQos {
    max_publishers: 2,
    max_subscribers: 4,
    max_nodes: 16,
    history_size: 2,
    subscriber_max_buffer_size: 4,
    subscriber_max_borrowed_samples: 2,
    safe_overflow: true,
    max_slice_len: MAX_CLOUD_POINTS,
};

/// Trajectory segments, up to [`MAX_WAYPOINTS`] waypoints; a face's four segments fit in a
/// subscriber's buffer.
pub const TRAJECTORY_QOS: PubSubQos = PubSubQos {
    max_publishers: 2,
    max_subscribers: 4,
    max_nodes: 16,
    history_size: 0,
    subscriber_max_buffer_size: 16,
    subscriber_max_borrowed_samples: 2,
    safe_overflow: false,
    max_slice_len: MAX_WAYPOINTS,
};

/// Events and states that a late subscriber needs the newest of (model, inspection results,
/// cell state).
pub const STATE_QOS: PubSubQos = PubSubQos {
    max_publishers: 2,
    max_subscribers: 8,
    max_nodes: 16,
    history_size: 1,
    subscriber_max_buffer_size: 16,
    subscriber_max_borrowed_samples: 2,
    safe_overflow: true,
    max_slice_len: 1,
};

/// The I/O module's and the belt's state: 100 Hz and every change. A reader takes every
/// sample (a button held for 200 ms, an emergency-stop chain open for a moment), so its buffer
/// holds more than a slice of the supervisor's waits brings in fast lockstep.
pub const DEVICE_STATE_QOS: PubSubQos = PubSubQos {
    max_publishers: 2,
    max_subscribers: 8,
    max_nodes: 16,
    history_size: 1,
    subscriber_max_buffer_size: 512,
    subscriber_max_borrowed_samples: 2,
    safe_overflow: true,
    max_slice_len: 1,
};

/// Heartbeats: one publisher per process of the cell.
pub const HEARTBEAT_QOS: PubSubQos = PubSubQos {
    max_publishers: 32,
    max_subscribers: 4,
    max_nodes: 40,
    history_size: 1,
    subscriber_max_buffer_size: 256,
    subscriber_max_borrowed_samples: 2,
    safe_overflow: true,
    max_slice_len: 1,
};

/// Commands from the supervisor (and tools) to one service.
pub const COMMAND_QOS: RpcQos = RpcQos {
    max_clients: 4,
    max_servers: 2,
    max_nodes: 8,
    max_active_requests_per_client: 4,
    max_response_buffer_size: 4,
};

/// A publish-subscribe service of one fixed-size payload type.
#[derive(Debug)]
pub struct Topic<T: 'static> {
    /// Service name.
    pub name: &'static str,
    /// Settings.
    pub qos: PubSubQos,
    payload: PhantomData<fn() -> T>,
}

/// A publish-subscribe service of a header followed by a slice of items.
#[derive(Debug)]
pub struct SliceTopic<H: 'static, P: 'static> {
    /// Service name.
    pub name: &'static str,
    /// Settings.
    pub qos: PubSubQos,
    payload: PhantomData<fn() -> (H, P)>,
}

/// A request-response service.
#[derive(Debug)]
pub struct Rpc<Req: 'static, Rep: 'static> {
    /// Service name.
    pub name: &'static str,
    /// Settings.
    pub qos: RpcQos,
    payload: PhantomData<fn() -> (Req, Rep)>,
}

impl<T> Topic<T> {
    const fn new(name: &'static str, qos: PubSubQos) -> Self {
        Self { name, qos, payload: PhantomData }
    }
}

impl<H, P> SliceTopic<H, P> {
    const fn new(name: &'static str, qos: PubSubQos) -> Self {
        Self { name, qos, payload: PhantomData }
    }
}

impl<Req, Rep> Rpc<Req, Rep> {
    const fn new(name: &'static str, qos: RpcQos) -> Self {
        Self { name, qos, payload: PhantomData }
    }

    /// Name of the event service replies are announced on.
    pub fn reply_event_name(&self) -> String {
        format!("{}/reply", self.name)
    }
}

/// Joint state from the robot drives (or the simulator), 1 kHz.
pub const JOINT_STATE: Topic<JointState> = Topic::new("sandcell/robot/joint_state", STREAM_QOS);
/// Joint commands from the controller, one per joint state.
pub const JOINT_COMMAND: Topic<JointCommand> =
    Topic::new("sandcell/robot/joint_command", STREAM_QOS);
/// The EtherCAT driver's drives and bus (cycles, losses, faults); hardware drivers only.
pub const ROBOT_STATUS: Topic<DriveStatus> = Topic::new("sandcell/robot/status", STATE_QOS);
/// Wrench samples from the force sensor (or the simulator), 1 kHz.
pub const WRENCH: Topic<WrenchSample> = Topic::new("sandcell/sensor/wrench", STREAM_QOS);

/// The force-sensor driver's link to its sensor (records, losses, silences); hardware drivers only.
pub const SENSOR_STATUS: Topic<SensorStatus> = Topic::new("sandcell/sensor/status", STATE_QOS);
/// The I/O module's inputs and outputs (or the simulator's), every 10 ms and on every change.
pub const IO_STATE: Topic<IoState> = Topic::new("sandcell/io/state", DEVICE_STATE_QOS);
/// The belt converter's feedback (or the simulator's), every 10 ms and on every change.
pub const BELT_STATE: Topic<BeltState> = Topic::new("sandcell/belt/state", DEVICE_STATE_QOS);
/// Point clouds captured by the scanner (or the simulator, or replayed from files).
pub const SCANNER_CLOUD: SliceTopic<CloudHeader, Point> =
    SliceTopic::new("sandcell/scanner/cloud", CLOUD_QOS);
/// The object model built by the modeler.
pub const OBJECT_MODEL: Topic<ObjectModel> = Topic::new("sandcell/modeler/model", STATE_QOS);
/// The modeler's merged, registered cloud of the object, in the object frame.
pub const MERGED_CLOUD: SliceTopic<CloudHeader, Point> =
    SliceTopic::new("sandcell/modeler/merged_cloud", CLOUD_QOS);
/// Trajectory segments from the planner.
pub const TRAJECTORY: SliceTopic<TrajectoryHeader, Waypoint> =
    SliceTopic::new("sandcell/planner/trajectory", TRAJECTORY_QOS);
/// The controller's status, one record per tick.
pub const CONTROLLER_STATUS: Topic<ControllerStatus> =
    Topic::new("sandcell/controller/status", STREAM_QOS);
/// Inspection results.
pub const INSPECTION: Topic<InspectionResult> = Topic::new("sandcell/inspector/result", STATE_QOS);
/// The supervisor's cell state.
pub const CELL_STATE: Topic<CellState> = Topic::new("sandcell/supervisor/cell_state", STATE_QOS);
/// Heartbeats of every process.
pub const HEARTBEAT: Topic<Heartbeat> = Topic::new("sandcell/health/heartbeat", HEARTBEAT_QOS);

/// Capture requests to the scanner.
pub const SCANNER_COMMAND: Rpc<ScannerRequest, ScannerReply> =
    Rpc::new("sandcell/scanner/command", COMMAND_QOS);
/// Requests to the modeler.
pub const MODELER_COMMAND: Rpc<ModelerRequest, ModelerReply> =
    Rpc::new("sandcell/modeler/command", COMMAND_QOS);
/// Requests to the planner.
pub const PLANNER_COMMAND: Rpc<PlannerRequest, PlannerReply> =
    Rpc::new("sandcell/planner/command", COMMAND_QOS);
/// Requests to the controller.
pub const CONTROLLER_COMMAND: Rpc<ControllerRequest, ControllerReply> =
    Rpc::new("sandcell/controller/command", COMMAND_QOS);
/// Requests to the inspector.
pub const INSPECTOR_COMMAND: Rpc<InspectorRequest, InspectorReply> =
    Rpc::new("sandcell/inspector/command", COMMAND_QOS);
/// Requests to the robot drives and the fixture (or the simulator).
pub const ROBOT_COMMAND: Rpc<DeviceRequest, DeviceReply> =
    Rpc::new("sandcell/robot/command", COMMAND_QOS);
/// Requests to the force sensor (or the simulator).
pub const SENSOR_COMMAND: Rpc<DeviceRequest, DeviceReply> =
    Rpc::new("sandcell/sensor/command", COMMAND_QOS);

/// Output requests to the I/O module (or the simulator).
pub const IO_COMMAND: Rpc<IoRequest, DeviceReply> = Rpc::new("sandcell/io/command", COMMAND_QOS);
/// Requests to the belt's frequency converter (or the simulator).
pub const BELT_COMMAND: Rpc<BeltRequest, DeviceReply> =
    Rpc::new("sandcell/belt/command", COMMAND_QOS);
/// Drills for the simulator (its surroundings: air, emergency stop, door, feeder, faults);
/// only the simulator serves it.
pub const SIM_COMMAND: Rpc<SimRequest, DeviceReply> = Rpc::new("sandcell/sim/command", COMMAND_QOS);

/// Requests to the supervisor (pause, resume, abort, device swap).
pub const SUPERVISOR_COMMAND: Rpc<SupervisorRequest, SupervisorReply> =
    Rpc::new("sandcell/supervisor/command", COMMAND_QOS);

/// Messaging pattern of a catalogue entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pattern {
    /// Publish-subscribe (with its paired event service).
    PublishSubscribe,
    /// Request-response (with its paired event services).
    RequestResponse,
}

/// One entry of the catalogue, for introspection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServiceInfo {
    /// Service name.
    pub name: &'static str,
    /// Messaging pattern.
    pub pattern: Pattern,
    /// Payload type name (request type for request-response).
    pub payload: &'static str,
    /// Slice element type name, or reply type name for request-response; empty otherwise.
    pub element: &'static str,
    /// Its quality of service.
    pub qos: Qos,
}

/// The quality of service of a catalogue entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Qos {
    /// Publish-subscribe.
    PubSub(PubSubQos),
    /// Request-response.
    Rpc(RpcQos),
}

impl core::fmt::Display for Qos {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Qos::PubSub(q) => write!(
                f,
                "history {}, buffer {}, {}, ≤{} pub ≤{} sub{}",
                q.history_size,
                q.subscriber_max_buffer_size,
                if q.safe_overflow { "overwrite oldest" } else { "blocking" },
                q.max_publishers,
                q.max_subscribers,
                if q.max_slice_len > 1 {
                    format!(", ≤{} elements", q.max_slice_len)
                } else {
                    String::new()
                }
            ),
            Qos::Rpc(q) => write!(
                f,
                "≤{} clients ≤{} servers, {} in flight per client",
                q.max_clients, q.max_servers, q.max_active_requests_per_client
            ),
        }
    }
}

/// The topics whose samples make the cell act: the joint commands the drives apply and the
/// trajectories the controller runs. Everything request-response is a command too. A tool never
/// publishes these into a cell that is live (`cellscope replay` refuses them whatever its flags).
pub const COMMAND_TOPICS: [&str; 2] = [JOINT_COMMAND.name, TRAJECTORY.name];

/// Every service of the cell.
pub fn catalogue() -> Vec<ServiceInfo> {
    vec![
        JOINT_STATE.info(),
        JOINT_COMMAND.info(),
        ROBOT_STATUS.info(),
        WRENCH.info(),
        SENSOR_STATUS.info(),
        IO_STATE.info(),
        BELT_STATE.info(),
        SCANNER_CLOUD.info(),
        OBJECT_MODEL.info(),
        MERGED_CLOUD.info(),
        TRAJECTORY.info(),
        CONTROLLER_STATUS.info(),
        INSPECTION.info(),
        CELL_STATE.info(),
        HEARTBEAT.info(),
        SCANNER_COMMAND.info(),
        MODELER_COMMAND.info(),
        PLANNER_COMMAND.info(),
        CONTROLLER_COMMAND.info(),
        INSPECTOR_COMMAND.info(),
        ROBOT_COMMAND.info(),
        SENSOR_COMMAND.info(),
        IO_COMMAND.info(),
        BELT_COMMAND.info(),
        SIM_COMMAND.info(),
        SUPERVISOR_COMMAND.info(),
    ]
}

/// The catalogue entry of a service name.
pub fn lookup(name: &str) -> Option<ServiceInfo> {
    catalogue().into_iter().find(|info| info.name == name)
}

fn type_name<T: ZeroCopySend>() -> &'static str {
    // SAFETY: `type_name` only returns the `#[type_name]` string given to the derive.
    unsafe { <T as ZeroCopySend>::type_name() }
}

impl<T: ZeroCopySend> Topic<T> {
    /// The catalogue entry.
    pub fn info(&self) -> ServiceInfo {
        ServiceInfo {
            name: self.name,
            pattern: Pattern::PublishSubscribe,
            payload: type_name::<T>(),
            element: "",
            qos: Qos::PubSub(self.qos),
        }
    }
}

impl<H: ZeroCopySend, P: ZeroCopySend> SliceTopic<H, P> {
    /// The catalogue entry.
    pub fn info(&self) -> ServiceInfo {
        ServiceInfo {
            name: self.name,
            pattern: Pattern::PublishSubscribe,
            payload: type_name::<H>(),
            element: type_name::<P>(),
            qos: Qos::PubSub(self.qos),
        }
    }
}

impl<Req: ZeroCopySend, Rep: ZeroCopySend> Rpc<Req, Rep> {
    /// The catalogue entry.
    pub fn info(&self) -> ServiceInfo {
        ServiceInfo {
            name: self.name,
            pattern: Pattern::RequestResponse,
            payload: type_name::<Req>(),
            element: type_name::<Rep>(),
            qos: Qos::Rpc(self.qos),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn catalogue_names_are_unique_and_match_the_types() {
        let catalogue = catalogue();
        let mut names: Vec<_> = catalogue.iter().map(|info| info.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), catalogue.len());
        assert!(catalogue.iter().all(|info| info.name.starts_with("sandcell/")));
        assert!(catalogue.iter().all(|info| info.payload.starts_with("sandcell/")));
        assert_eq!(lookup(JOINT_STATE.name).unwrap().payload, "sandcell/JointState");
        assert_eq!(lookup(SCANNER_CLOUD.name).unwrap().element, "sandcell/Point");
        assert_eq!(lookup(PLANNER_COMMAND.name).unwrap().element, "sandcell/PlannerReply");
        assert!(lookup("sandcell/none").is_none());
    }
}
