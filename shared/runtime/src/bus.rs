//! The bus: iceoryx2 publish–subscribe for data plus an iceoryx2 event per channel for
//! wake-ups. This file is the one place that sets QoS.

use crate::{ClockMode, RuntimeError};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::time::Duration;
use steadytip_contract::Payload;

/// Samples a subscriber can hold: a 1 s stall of a stage (SIGSTOP, a host that stops a VM) at
/// 2 kHz is 2000 samples; twice that so the stall plus the backlog it leaves downstream still
/// loses nothing for the logger.
pub const BUFFER_SAMPLES: usize = 4096;
/// Samples the publisher keeps for late joiners: a restarted logger takes these back
/// (zero-loss logging), a restarted stage asks for none.
pub const HISTORY_SAMPLES: usize = 2048;
/// Subscribers per channel: the stage, the logger, tools and outside clients.
pub const MAX_SUBSCRIBERS: usize = 8;
/// Publishers per channel: the owner's plus spare slots (see [`Qos::max_publishers`]).
pub const MAX_PUBLISHERS: usize = 4;
/// Nodes per service: all processes of a pipeline plus tools and restarts in flight.
pub const MAX_NODES: usize = 16;

/// The QoS of one channel, derived from its name and the clock mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    pub buffer: usize,
    pub history: usize,
    /// Publishers a channel admits. One is the owner's; the others are slots an outside process can
    /// take without locking our restarted process out (with one slot, a stray publisher that
    /// grabbed it when the owner died kept the restarted owner from ever publishing again). What keeps outside
    /// samples out of the control path is the owner table (`owners.rs`), not the slot count.
    pub max_publishers: usize,
    pub max_subscribers: usize,
    /// Realtime: a full buffer drops its oldest sample (a stalled logger must never stall the
    /// control path). Lockstep: the publisher waits (nothing is ever dropped, runs are
    /// deterministic).
    pub safe_overflow: bool,
}

impl Qos {
    pub fn of(channel: &str, mode: ClockMode) -> Qos {
        let health = channel.starts_with("health/");
        Qos {
            buffer: if health { 64 } else { BUFFER_SAMPLES },
            history: if health { 0 } else { HISTORY_SAMPLES },
            max_publishers: MAX_PUBLISHERS,
            max_subscribers: MAX_SUBSCRIBERS,
            // Health never blocks: the logger subscribes to its own health.
            safe_overflow: health || mode == ClockMode::Realtime,
        }
    }
}

/// How a subscriber uses its channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// A pipeline stage: woken by the channel's event, wants no history (old samples are stale).
    Stage,
    /// The logger or a tool: drains on its own schedule, takes the publisher's history.
    Recorder,
    /// A stage's secondary input, read whenever its main input wakes it: no wake-ups of its
    /// own (an undrained listener would fill its socket), no history.
    Polled,
}

pub struct Bus {
    node: Node<ipc::Service>,
    instance: String,
    mode: ClockMode,
    handoff: bool,
    /// The run's owner table: inputs opened after [`Bus::set_owners`] drop foreign samples.
    owners: Option<std::rc::Rc<crate::owners::Owners>>,
}

type PsFactory<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;

impl Bus {
    /// Join the bus as process `process` of pipeline `instance`. Cleans up the resources of
    /// dead processes first, so a restarted process can take its port back.
    pub fn open(instance: &str, process: &str, mode: ClockMode) -> Result<Bus, RuntimeError> {
        set_log_level(LogLevel::Error);
        cleanup_dead_nodes();
        let name = NodeName::new(&format!("{instance}-{process}"))
            .map_err(|e| RuntimeError::bus("node name", e))?;
        let node = NodeBuilder::new()
            .name(&name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| RuntimeError::bus(format!("create node {instance}-{process}"), e))?;
        Ok(Bus {
            node,
            instance: instance.to_string(),
            mode,
            handoff: false,
            owners: None,
        })
    }

    /// Take samples only from the processes the run's owner table names for each channel
    /// (`owners.rs`); inputs opened before this call take every sample.
    pub fn set_owners(&mut self, owners: Option<crate::owners::Owners>) {
        self.owners = owners.map(std::rc::Rc::new);
    }

    /// Yield the CPU after every publish, so that a consumer woken on the same CPU runs at once
    /// instead of after this process's own tail work. Measured here with the chain on one CPU:
    /// each hop drops from ~9–16 µs to ~7–8 µs (README, "Latency").
    pub fn set_handoff(&mut self, on: bool) {
        self.handoff = on;
    }

    /// The clock mode the bus was opened in.
    pub fn mode(&self) -> ClockMode {
        self.mode
    }

    fn service_name(&self, channel: &str) -> Result<ServiceName, RuntimeError> {
        let full = steadytip_contract::service_name(&self.instance, channel);
        ServiceName::new(&full).map_err(|e| RuntimeError::bus(format!("service name {full}"), e))
    }

    fn pubsub<T: Payload>(&self, channel: &str) -> Result<PsFactory<T>, RuntimeError> {
        let q = Qos::of(channel, self.mode);
        self.node
            .service_builder(&self.service_name(channel)?)
            .publish_subscribe::<T>()
            .max_publishers(q.max_publishers)
            .max_subscribers(q.max_subscribers)
            .max_nodes(MAX_NODES)
            .subscriber_max_buffer_size(q.buffer)
            .history_size(q.history)
            .enable_safe_overflow(q.safe_overflow)
            .open_or_create()
            .map_err(|e| {
                RuntimeError::bus(
                    format!(
                        "open channel {}/{channel} ({}, {} mode)",
                        self.instance,
                        T::TYPE_NAME,
                        self.mode.as_str()
                    ),
                    e,
                )
            })
    }

    fn event(
        &self,
        channel: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, RuntimeError>
    {
        self.node
            .service_builder(&self.service_name(channel)?)
            .event()
            .max_notifiers(MAX_PUBLISHERS)
            .max_listeners(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| RuntimeError::bus(format!("open event {}/{channel}", self.instance), e))
    }

    /// The publisher of `channel`.
    pub fn output<T: Payload>(&self, channel: &str) -> Result<Output<T>, RuntimeError> {
        let q = Qos::of(channel, self.mode);
        let ps = self.pubsub::<T>(channel)?;
        let strategy = if q.safe_overflow {
            BackpressureStrategy::DiscardData
        } else {
            BackpressureStrategy::RetryUntilDelivered
        };
        let publisher = ps
            .publisher_builder()
            .backpressure_strategy(strategy)
            .create()
            .map_err(|e| {
                RuntimeError::bus(
                    format!(
                        "publish on {}/{channel} ({MAX_PUBLISHERS} publishers per channel)",
                        self.instance
                    ),
                    e,
                )
            })?;
        let notifier = self
            .event(channel)?
            .notifier_builder()
            .create()
            .map_err(|e| RuntimeError::bus(format!("notifier {}/{channel}", self.instance), e))?;
        Ok(Output {
            publisher,
            notifier,
            handoff: self.handoff,
            sent: std::cell::Cell::new(0),
        })
    }

    /// A subscriber of `channel`.
    pub fn input<T: Payload>(&self, channel: &str, role: Role) -> Result<Input<T>, RuntimeError> {
        let q = Qos::of(channel, self.mode);
        let ps = self.pubsub::<T>(channel)?;
        let subscriber = ps
            .subscriber_builder()
            .buffer_size(q.buffer)
            .history_request(if role == Role::Recorder { q.history } else { 0 })
            .create()
            .map_err(|e| RuntimeError::bus(format!("subscribe {}/{channel}", self.instance), e))?;
        let listener =
            match role {
                Role::Stage => Some(self.event(channel)?.listener_builder().create().map_err(
                    |e| RuntimeError::bus(format!("listener {}/{channel}", self.instance), e),
                )?),
                Role::Recorder | Role::Polled => None,
            };
        let owner = match (&self.owners, steadytip_contract::publisher_of(channel)) {
            (Some(o), Some(p)) => Some((o.clone(), p.to_string())),
            _ => None,
        };
        Ok(Input {
            subscriber,
            listener,
            channel: channel.to_string(),
            owner,
        })
    }
}

/// Remove what SIGKILLed processes left behind (their ports hold slots, e.g. the one
/// publisher a channel allows). Returns how many dead nodes were cleaned.
pub fn cleanup_dead_nodes() -> usize {
    let mut cleaned = 0;
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            if view.try_remove_stale_resources().is_ok() {
                cleaned += 1;
            }
        }
        CallbackProgression::Continue
    });
    cleaned
}

/// Pids of the live processes holding a node of this name (`<instance>-<process>`): a second
/// pipeline with the same instance name finds the first one's launcher here.
pub fn live_node_pids(name: &str) -> Vec<u32> {
    use iceoryx2::node::NodeView;
    set_log_level(LogLevel::Error);
    let mut pids = Vec::new();
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::Alive(view) = state {
            if let Some(d) = view.details() {
                if d.name().as_str() == name {
                    pids.push(
                        view.id()
                            .pid::<ipc::Service>()
                            .map_or(0, |p| p.value() as u32),
                    );
                }
            }
        }
        CallbackProgression::Continue
    });
    pids
}

/// Name and pid of every live node whose name starts with `prefix`: `"<instance>-"` lists every
/// process that still holds a node of that pipeline (a launcher, or a process it started that
/// outlived it), whatever its process name.
pub fn live_nodes_with_prefix(prefix: &str) -> Vec<(String, u32)> {
    use iceoryx2::node::NodeView;
    set_log_level(LogLevel::Error);
    let mut nodes = Vec::new();
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::Alive(view) = state {
            if let Some(d) = view.details() {
                let name = d.name().as_str();
                if name.starts_with(prefix) {
                    let pid = view
                        .id()
                        .pid::<ipc::Service>()
                        .map_or(0, |p| p.value() as u32);
                    nodes.push((name.to_string(), pid));
                }
            }
        }
        CallbackProgression::Continue
    });
    nodes
}

pub struct Output<T: Payload> {
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    handoff: bool,
    /// Sends so far: stamped into each header as `pub_count`.
    sent: std::cell::Cell<u32>,
}

impl<T: Payload> Output<T> {
    /// Send one sample and wake the subscribers' listeners.
    pub fn send(&self, value: &T) -> Result<(), RuntimeError> {
        self.put(value)?;
        self.notify();
        Ok(())
    }

    /// Send one sample without waking anyone or yielding: for samples no consumer can act on
    /// in time (a stall's backlog, flagged stale), sent in a burst that ends with one
    /// [`Self::notify`]. The consumers still receive every one, in order.
    pub fn send_quiet(&self, value: &T) -> Result<(), RuntimeError> {
        self.put(value)
    }

    /// Wake the subscribers' listeners (and yield, with handoff on).
    pub fn notify(&self) {
        // A failed wake-up is not a lost sample: the consumer still drains on its next wake.
        let _ = self.notifier.notify();
        if self.handoff {
            // SAFETY: sched_yield has no arguments and cannot fail on Linux.
            unsafe { libc::sched_yield() };
        }
    }

    fn put(&self, value: &T) -> Result<(), RuntimeError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| RuntimeError::bus(format!("loan {}", T::CHANNEL), e))?;
        let mut value = *value;
        value.header_mut().pub_count = self.sent.get();
        self.sent.set(self.sent.get().wrapping_add(1));
        sample
            .write_payload(value)
            .send()
            .map_err(|e| RuntimeError::bus(format!("send {}", T::CHANNEL), e))?;
        Ok(())
    }
}

pub struct Input<T: Payload> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    listener: Option<Listener<ipc::Service>>,
    channel: String,
    /// The owner table and the process that owns this channel.
    owner: Option<(std::rc::Rc<crate::owners::Owners>, String)>,
}

/// A received sample and where it came from.
#[derive(Debug, Clone, Copy)]
pub struct Received<T> {
    pub value: T,
    /// Process id of the publisher (0 if iceoryx2 could not tell).
    pub pid: u32,
    /// Published by the channel's owner (always true for an input without an owner table).
    pub owned: bool,
}

impl<T: Payload> Input<T> {
    /// The next queued sample from the channel's owner, copied out of shared memory; foreign
    /// samples are dropped and counted (`owners::foreign_rejected`).
    pub fn recv(&self) -> Result<Option<T>, RuntimeError> {
        while let Some(r) = self.recv_any()? {
            if r.owned {
                return Ok(Some(r.value));
            }
            crate::owners::count_foreign();
        }
        Ok(None)
    }

    /// The next queued sample whoever published it (the logger keeps foreign ones apart).
    pub fn recv_any(&self) -> Result<Option<Received<T>>, RuntimeError> {
        match self.subscriber.receive() {
            Ok(Some(s)) => {
                let pid = s
                    .header()
                    .node_id()
                    .pid::<ipc::Service>()
                    .map_or(0, |p| p.value() as u32);
                let owned = self
                    .owner
                    .as_ref()
                    .is_none_or(|(table, process)| table.accepts(process, pid));
                Ok(Some(Received {
                    value: *s.payload(),
                    pid,
                    owned,
                }))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(RuntimeError::bus(format!("receive {}", self.channel), e)),
        }
    }

    pub fn channel(&self) -> &str {
        &self.channel
    }

    /// The listener behind this input's wake-ups (stage role only).
    pub fn listener(&self) -> Option<&Listener<ipc::Service>> {
        self.listener.as_ref()
    }

    /// Consume pending wake-ups, or the WaitSet keeps firing.
    pub fn clear_events(&self) {
        if let Some(l) = &self.listener {
            let _ = l.try_wait(|_| {});
        }
    }

    /// After a wake's callback: consume the wake-ups, and tell whether a sample came in since
    /// the callback's last receive (its wake-up may just have been consumed with the others,
    /// so the caller must run the callback again instead of waiting; the look at the queue is
    /// shared memory, no system call). Consuming after the callback, not before it, keeps the
    /// listener's receive off the critical path: right after the wake-up's context switch it
    /// cost each hop 2.5–3.3 µs here (README, "Latency"), though a system call itself is
    /// 0.1 µs.
    pub fn settle(&self) -> bool {
        self.clear_events();
        self.subscriber.has_samples().unwrap_or(false)
    }
}

/// Why the callback of [`wait_loop`] was called.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// The input's event fired: drain it.
    Data,
    /// Nothing arrived within the timeout.
    Timeout,
    /// SIGINT/SIGTERM: drain what is queued and return `false`.
    Signal,
}

/// The one way a consumer sleeps: a WaitSet on the input's event (never polling), waking at the
/// latest after `timeout` so that staleness and shutdown are noticed. Calls `on_wake` after each
/// wake until it returns `Ok(false)`. The wake-ups are consumed after the callback
/// ([`Input::settle`]), so the listener's receive is not between a wake and the publish.
pub fn wait_loop<T: Payload>(
    input: &Input<T>,
    timeout: Duration,
    on_wake: impl FnMut(Wake) -> Result<bool, RuntimeError>,
) -> Result<(), RuntimeError> {
    crate::timer::wait_on(input, None, timeout, on_wake)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;
    use steadytip_contract::HealthSample;

    /// The wake-ups are consumed after the callback. A sample that comes after the callback's
    /// last receive has its wake-up consumed with the others, so the loop must call back at
    /// once instead of sleeping until the timeout (or the next sample) — nothing waits.
    #[test]
    fn a_sample_whose_wake_up_was_consumed_is_still_handled_at_once() {
        let inst = format!("bus-settle-{}", std::process::id());
        let bus = Bus::open(&inst, "test", ClockMode::Realtime).unwrap();
        let out = bus.output::<HealthSample>("health/x").unwrap();
        let input = bus.input::<HealthSample>("health/x", Role::Stage).unwrap();
        let timeout = Duration::from_secs(5);
        let mut seen = Vec::new();
        let start = Instant::now();
        out.send(&HealthSample::default()).unwrap();
        wait_loop(&input, timeout, |wake| {
            assert_eq!(wake, Wake::Data, "no timeout: each call follows a sample");
            while let Some(s) = input.recv().unwrap() {
                seen.push(s.processed);
            }
            // The race: the next sample is published after the drain, before the wake-ups
            // are consumed.
            if seen.len() < 3 {
                let next = HealthSample {
                    processed: seen.len() as u64,
                    ..Default::default()
                };
                out.send(&next).unwrap();
            }
            Ok(seen.len() < 3)
        })
        .unwrap();
        assert_eq!(seen, vec![0, 1, 2]);
        assert!(start.elapsed() < timeout, "waited for a timeout");
    }
}
