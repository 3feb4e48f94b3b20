//! Domain events: what happened in the clinic, told to every subscriber in the order they
//! subscribed, each awaited before the next (so when an operation returns, its agents have
//! their messages queued and the dashboards their frames — as before the bus existed).
//!
//! Subscribers are the agent dispatcher (`crate::agents::Dispatcher`: assignments, start and
//! stop, prescription dispatch), the live view (`crate::live::SessionFeed`) and the
//! identification job (`crate::jobs::identification::Trigger`). A subscriber handles its own
//! failures (logs them; agents resynchronise on reconnect): a publish never fails.
//!
//! The subscriber list sits behind a `std::sync::RwLock` taken to subscribe or to clone the
//! list, never across `.await`.

use std::future::Future;
use std::pin::Pin;
use std::sync::{Arc, RwLock};

use super::model::{Outcome, Session};

/// What happened.
#[derive(Debug, Clone)]
pub enum ClinicEvent {
    /// A session went scheduled → running (committed).
    SessionStarted { session: Session },
    /// A running session ended (committed); `session` is the stored row after the stop.
    SessionStopped { session: Session, outcome: Outcome },
    /// A scheduled session was cancelled, marked missed or rescheduled (committed): no robot
    /// is involved, the dashboards are told.
    SessionChanged { session: Session },
    /// A prescription was approved (committed) for `patient_id`.
    PrescriptionApproved {
        prescription_id: i64,
        patient_id: i64,
    },
}

pub type BoxFuture<'a> = Pin<Box<dyn Future<Output = ()> + Send + 'a>>;

/// One reaction to the clinic's events.
pub trait Subscriber: Send + Sync + std::fmt::Debug {
    fn on_event<'a>(&'a self, event: &'a ClinicEvent) -> BoxFuture<'a>;
}

/// The clinic's event bus.
#[derive(Debug, Default)]
pub struct EventBus {
    subscribers: RwLock<Vec<Arc<dyn Subscriber>>>,
}

impl EventBus {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn subscribe(&self, s: Arc<dyn Subscriber>) {
        if let Ok(mut subs) = self.subscribers.write() {
            subs.push(s);
        }
    }

    /// Tell every subscriber, in order.
    pub async fn publish(&self, event: ClinicEvent) {
        let subs = match self.subscribers.read() {
            Ok(s) => s.clone(),
            Err(poisoned) => poisoned.into_inner().clone(),
        };
        for s in subs {
            s.on_event(&event).await;
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Mutex;

    use super::*;

    #[derive(Debug)]
    struct Log(&'static str, Arc<Mutex<Vec<String>>>);

    impl Subscriber for Log {
        fn on_event<'a>(&'a self, event: &'a ClinicEvent) -> BoxFuture<'a> {
            Box::pin(async move {
                tokio::task::yield_now().await;
                let what = match event {
                    ClinicEvent::PrescriptionApproved {
                        prescription_id, ..
                    } => format!("approved {prescription_id}"),
                    other => format!("{other:?}"),
                };
                if let Ok(mut l) = self.1.lock() {
                    l.push(format!("{}: {what}", self.0));
                }
            })
        }
    }

    #[tokio::test]
    async fn subscribers_hear_every_event_in_subscription_order() {
        let log = Arc::new(Mutex::new(Vec::new()));
        let bus = EventBus::new();
        bus.subscribe(Arc::new(Log("agents", log.clone())));
        bus.subscribe(Arc::new(Log("live", log.clone())));
        for id in [1, 2] {
            bus.publish(ClinicEvent::PrescriptionApproved {
                prescription_id: id,
                patient_id: 7,
            })
            .await;
        }
        let got = log.lock().map(|l| l.clone()).unwrap_or_default();
        assert_eq!(
            got,
            [
                "agents: approved 1",
                "live: approved 1",
                "agents: approved 2",
                "live: approved 2"
            ]
        );
    }
}
