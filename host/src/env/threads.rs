//! Persistent worker threads for stepping environments in parallel (the Python package's
//! vector env): a job moves to a thread and back through channels, so nothing is shared and
//! no thread is spawned per step.
//!
//! Spawning scoped threads at every step cost about as much as a snake tick (~70 µs), which
//! made a vector env of snakes slower than one snake. The threads here live as long as the
//! pool; a job (e.g. a chunk of robots and their actions) is moved to one, worked on, and
//! moved back.

use std::sync::mpsc::{channel, Receiver, RecvError, Sender, TryRecvError};
use std::sync::Mutex;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long a waiting thread spins before it blocks. A blocked thread woke about 90 µs late
/// on this 2-core VM, more than a snake tick (46 µs): a step of 2 snakes on 2 threads was
/// slower than 1 on one. Spinning this long covers the gap between two steps of a Python
/// loop and a worker's chunk; a thread that waits longer (the learner stopped stepping)
/// blocks and costs nothing.
const SPIN: Duration = Duration::from_micros(300);

/// `rx.recv()`, spinning for up to [`SPIN`] first.
fn recv_spinning<T>(rx: &Receiver<T>) -> Result<T, RecvError> {
    let t0 = Instant::now();
    loop {
        match rx.try_recv() {
            Ok(v) => return Ok(v),
            Err(TryRecvError::Disconnected) => return Err(RecvError),
            Err(TryRecvError::Empty) if t0.elapsed() >= SPIN => return rx.recv(),
            Err(TryRecvError::Empty) => std::hint::spin_loop(),
        }
    }
}

/// A thread of the pool ended while it held a job: `work` panicked on it.
#[derive(Debug)]
pub struct WorkerDied;

struct Worker<T> {
    jobs: Option<Sender<T>>,
    /// Behind a mutex only so that the pool is `Sync` (a Python class must be); `run` takes
    /// `&self` and is the only reader.
    done: Mutex<Receiver<T>>,
    handle: Option<JoinHandle<()>>,
}

/// `threads` persistent threads, each running `work` on the jobs it is given.
pub struct Pool<T: Send + 'static> {
    workers: Vec<Worker<T>>,
    work: fn(&mut T),
}

impl<T: Send + 'static> Pool<T> {
    /// A pool of `threads` threads (0: every job runs on the caller's thread).
    pub fn new(threads: usize, work: fn(&mut T)) -> Pool<T> {
        let workers = (0..threads)
            .map(|_| {
                let (jobs, rx) = channel::<T>();
                let (tx, done) = channel::<T>();
                let handle = std::thread::spawn(move || {
                    // Ends when the pool drops its sender, or when the caller is gone.
                    while let Ok(mut job) = recv_spinning(&rx) {
                        work(&mut job);
                        if tx.send(job).is_err() {
                            break;
                        }
                    }
                });
                Worker {
                    jobs: Some(jobs),
                    done: Mutex::new(done),
                    handle: Some(handle),
                }
            })
            .collect();
        Pool { workers, work }
    }

    /// Runs `work` on every job and returns them in their order: the first job on this
    /// thread, the others one per pool thread (at most `threads + 1` jobs; any beyond run
    /// here too). A job whose thread died is lost, and the call fails.
    pub fn run(&self, jobs: Vec<T>) -> Result<Vec<T>, WorkerDied> {
        let mut jobs = jobs.into_iter();
        let first = jobs.next();
        let mut sent = 0;
        let mut here: Vec<T> = Vec::new();
        for job in jobs {
            match self.workers.get(sent).and_then(|w| w.jobs.as_ref()) {
                Some(tx) => {
                    tx.send(job).map_err(|_| WorkerDied)?;
                    sent += 1;
                }
                None => here.push(job),
            }
        }
        let mut out = Vec::with_capacity(1 + sent + here.len());
        if let Some(mut job) = first {
            (self.work)(&mut job);
            out.push(job);
        }
        for w in &self.workers[..sent] {
            let done = w.done.lock().map_err(|_| WorkerDied)?;
            out.push(recv_spinning(&done).map_err(|_| WorkerDied)?);
        }
        for mut job in here {
            (self.work)(&mut job);
            out.push(job);
        }
        Ok(out)
    }
}

impl<T: Send + 'static> Drop for Pool<T> {
    fn drop(&mut self) {
        for w in &mut self.workers {
            w.jobs = None;
        }
        for w in &mut self.workers {
            if let Some(h) = w.handle.take() {
                // A thread that panicked has already failed its `run`; nothing to add.
                let _ = h.join();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(v: &mut [u64; 3]) {
        v.iter_mut().for_each(|x| *x *= *x);
    }

    #[test]
    fn jobs_come_back_in_order_worked_on() {
        let pool = Pool::new(2, square);
        for round in 0..50u64 {
            // 4 jobs on 2 threads + the caller: the last one runs on the caller too.
            let jobs: Vec<[u64; 3]> = (0..4).map(|k| [round, k, k + 1]).collect();
            let out = pool.run(jobs).unwrap();
            let want: Vec<[u64; 3]> = (0..4)
                .map(|k| [round * round, k * k, (k + 1) * (k + 1)])
                .collect();
            assert_eq!(out, want);
        }
    }

    #[test]
    fn a_panicking_job_fails_the_run() {
        fn boom(v: &mut [u64; 1]) {
            if v[0] == 13 {
                panic!("unlucky");
            }
        }
        let pool = Pool::new(1, boom);
        assert!(pool.run(vec![[1], [2]]).is_ok());
        assert!(pool.run(vec![[1], [13]]).is_err());
        // The dead thread stays dead: later runs that need it fail too, and drop joins.
        assert!(pool.run(vec![[1], [2]]).is_err());
    }
}
