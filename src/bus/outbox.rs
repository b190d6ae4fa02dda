//! Messages on their way out of a session. The flight only queues them; a sender thread puts
//! them on the bus. State samples and events have a thread each, so a subscriber that stops
//! reading slows neither the flight nor the other subscribers:
//! - samples (state, action, reward, metrics) are put with `CongestionControl::Drop`: a
//!   subscriber whose queue is full misses them, and where the sender itself falls behind the
//!   oldest queued samples go (counted), never the flight's time;
//! - events (an episode's start and end, notes) are put with `CongestionControl::Block` at a
//!   higher priority, and queue without bound: a live subscriber gets every one, in order,
//!   while Zenoh closes a link that stays blocked (`wait_before_close`).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use zenoh::pubsub::Publisher;
use zenoh::Wait;

/// A sample's attachment (rmw_zenoh's: sequence number, timestamp, GID).
pub type Attachment = [u8; 33];

#[derive(Default)]
struct Queue {
    /// (publisher index, payload, attachment), oldest first.
    messages: VecDeque<(usize, Vec<u8>, Option<Attachment>)>,
    closed: bool,
}

struct Shared {
    queue: Mutex<Queue>,
    ready: Condvar,
    /// Samples let go because the sender fell behind.
    dropped: AtomicU64,
    /// Messages put on the bus.
    sent: AtomicU64,
}

/// A queue and the thread that empties it onto some publishers.
pub struct Outbox {
    shared: Arc<Shared>,
    /// Most messages queued (the oldest go beyond it); `None`: every message waits its turn.
    capacity: Option<usize>,
    thread: Option<JoinHandle<()>>,
}

impl Outbox {
    /// Starts the sender thread `name` for `publishers` (a message names one by index).
    pub fn start(
        name: &str,
        publishers: Vec<Publisher<'static>>,
        capacity: Option<usize>,
    ) -> std::io::Result<Outbox> {
        let shared = Arc::new(Shared {
            queue: Mutex::new(Queue::default()),
            ready: Condvar::new(),
            dropped: AtomicU64::new(0),
            sent: AtomicU64::new(0),
        });
        let worker = shared.clone();
        let thread = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || loop {
                let next = {
                    let mut q = worker.queue.lock().expect("outbox lock");
                    loop {
                        if let Some(m) = q.messages.pop_front() {
                            break Some(m);
                        }
                        if q.closed {
                            break None;
                        }
                        q = worker.ready.wait(q).expect("outbox lock");
                    }
                };
                let Some((index, bytes, attachment)) = next else {
                    return;
                };
                let put = publishers[index].put(bytes);
                let put = match attachment {
                    Some(a) => put.attachment(a.to_vec()),
                    None => put,
                };
                // A failed put (no route yet) is not the flight's problem.
                let _ = put.wait();
                worker.sent.fetch_add(1, Ordering::Relaxed);
            })?;
        Ok(Outbox {
            shared,
            capacity,
            thread: Some(thread),
        })
    }

    /// Queues `bytes` for publisher `index`; never waits for the bus.
    pub fn send(&self, index: usize, bytes: Vec<u8>) {
        self.send_all([(index, bytes)]);
    }

    /// Queues several messages at once (one wake-up of the sender).
    pub fn send_all(&self, messages: impl IntoIterator<Item = (usize, Vec<u8>)>) {
        self.send_attached(messages.into_iter().map(|(i, b)| (i, b, None)));
    }

    /// Queues several messages, each with its attachment if any (one wake-up of the sender).
    pub fn send_attached(
        &self,
        messages: impl IntoIterator<Item = (usize, Vec<u8>, Option<Attachment>)>,
    ) {
        let Ok(mut q) = self.shared.queue.lock() else {
            return;
        };
        // The sender waits only on an empty queue: wake it only then.
        let wake = q.messages.is_empty();
        for m in messages {
            if let Some(cap) = self.capacity {
                while q.messages.len() >= cap {
                    q.messages.pop_front();
                    self.shared.dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
            q.messages.push_back(m);
        }
        drop(q);
        if wake {
            self.shared.ready.notify_one();
        }
    }

    /// Messages let go because the sender fell behind.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }

    /// Messages put on the bus so far.
    pub fn sent(&self) -> u64 {
        self.shared.sent.load(Ordering::Relaxed)
    }

    /// Messages waiting.
    pub fn queued(&self) -> usize {
        self.shared
            .queue
            .lock()
            .map(|q| q.messages.len())
            .unwrap_or(0)
    }

    /// Puts what is queued, then stops the thread; waits at most `patience` for that (a put
    /// blocked on a subscriber that stopped reading is left to fail when the session closes).
    pub fn close(&mut self, patience: Duration) {
        if let Ok(mut q) = self.shared.queue.lock() {
            q.closed = true;
        }
        self.shared.ready.notify_one();
        let Some(t) = self.thread.take() else {
            return;
        };
        let started = Instant::now();
        while !t.is_finished() && started.elapsed() < patience {
            std::thread::sleep(Duration::from_millis(2));
        }
        if t.is_finished() {
            let _ = t.join();
        }
    }
}

impl Drop for Outbox {
    fn drop(&mut self) {
        self.close(Duration::from_secs(1));
    }
}
