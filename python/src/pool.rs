//! The vector environment's sub-environments and the threads that step them.
//!
//! Each sub-environment is a [`Slot`]: its `FidvrEnv`, the job of the current call (step or
//! reset) and its result. A [`Pool`] keeps `threads - 1` worker threads alive for the
//! environment's lifetime (spawning threads on every call would cost more than the
//! bookkeeping of a step); slot `i` is always run by thread `i % threads`, thread 0 being the
//! caller. A call bumps a counter the workers wait on, runs its own share, and waits for the
//! workers' count of finished shares; waiting spins briefly before it sleeps. A panic inside
//! a slot is caught and reported as that slot's error, so it can never cross into Python.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use sim_core::env::{Environment, EpisodeEnd, FidvrEnv};
use sim_core::scenario::FaultScenario;

/// What a slot does in the current call.
#[derive(Debug, Default)]
pub(crate) enum Job {
    /// Nothing.
    #[default]
    Idle,
    /// One control step with `Slot::action`.
    Step,
    /// Start an episode of this scenario.
    Reset(FaultScenario),
}

/// The latest result of a slot (a step's, or a reset's with zero reward).
#[derive(Debug, Clone, Default)]
pub(crate) struct Out {
    pub obs: Vec<f64>,
    pub reward: f64,
    pub done: bool,
    pub end: Option<EpisodeEnd>,
    pub time_s: f64,
    pub shed_mw: Vec<f64>,
    pub remaining_load_mw: f64,
    pub failed: bool,
    pub invalid_actions: usize,
    pub unconverged_network_solutions: usize,
    pub diverged: Option<String>,
    /// A reset the environment refused, or an internal error; the call raises it.
    pub error: Option<String>,
}

/// One sub-environment.
#[derive(Debug)]
pub(crate) struct Slot {
    pub env: FidvrEnv,
    pub scenario: Option<FaultScenario>,
    /// An episode is running (reset, not yet done).
    pub running: bool,
    pub action: Vec<f64>,
    pub job: Job,
    pub out: Out,
    /// Seconds spent in `FidvrEnv::step`.
    pub rust_s: f64,
    pub steps: u64,
}

impl Slot {
    pub(crate) fn new(env: FidvrEnv) -> Slot {
        let n_act = env.info().action_size;
        let n_obs = env.info().observation_size;
        Slot {
            env,
            scenario: None,
            running: false,
            action: vec![1.0; n_act],
            job: Job::Idle,
            out: Out {
                obs: vec![0.0; n_obs],
                shed_mw: vec![0.0; n_act],
                ..Out::default()
            },
            rust_s: 0.0,
            steps: 0,
        }
    }

    /// Runs the slot's job.
    fn run(&mut self) {
        match std::mem::take(&mut self.job) {
            Job::Idle => {}
            Job::Reset(scenario) => match self.env.reset(&scenario) {
                Ok(obs) => {
                    let info = self.env.info();
                    let remaining = info
                        .action_initial_mw
                        .iter()
                        .find(|(op, _)| *op == scenario.operating_point)
                        .map_or(0.0, |(_, mw)| mw.iter().sum());
                    self.out = Out {
                        obs,
                        reward: 0.0,
                        done: false,
                        end: None,
                        time_s: self.env.simulator().time(),
                        shed_mw: vec![0.0; info.action_size],
                        remaining_load_mw: remaining,
                        failed: false,
                        invalid_actions: 0,
                        unconverged_network_solutions: 0,
                        diverged: None,
                        error: None,
                    };
                    self.running = true;
                    self.scenario = Some(scenario);
                }
                Err(e) => {
                    self.running = false;
                    self.out.error = Some(e.to_string());
                }
            },
            Job::Step => {
                let t = Instant::now();
                let st = self.env.step(&self.action);
                self.rust_s += t.elapsed().as_secs_f64();
                self.steps += 1;
                self.running = !st.done;
                self.out = Out {
                    obs: st.obs,
                    reward: st.reward,
                    done: st.done,
                    end: st.info.end,
                    time_s: st.info.time_s,
                    shed_mw: st.info.shed_mw,
                    remaining_load_mw: st.info.remaining_load_mw,
                    failed: st.info.failed,
                    invalid_actions: st.info.invalid_actions,
                    unconverged_network_solutions: st.info.unconverged_network_solutions,
                    diverged: st.info.diverged,
                    error: None,
                };
            }
        }
    }

    /// Runs the job, turning a panic into the slot's error (the slot is then out of its
    /// episode).
    fn run_guarded(&mut self) {
        if catch_unwind(AssertUnwindSafe(|| self.run())).is_err() {
            self.running = false;
            self.job = Job::Idle;
            self.out.error = Some("internal error: the simulation panicked".into());
        }
    }
}

/// Locks a slot; a poisoned lock (a panic we caught inside) still holds a usable slot.
pub(crate) fn lock(slot: &Mutex<Slot>) -> MutexGuard<'_, Slot> {
    slot.lock().unwrap_or_else(|e| e.into_inner())
}

/// How long a thread polls (yielding) before it sleeps, waiting for the next call (workers) or for the
/// workers (the caller). Training loops call `step` back to back, a few microseconds of Python
/// apart: spinning over that gap saves waking a sleeping thread (a system call on one side, a
/// reschedule on the other, both per step), and the spin is bounded when the calls stop.
const SPIN: Duration = Duration::from_micros(100);

/// A counter that threads wait on: poll for up to [`SPIN`], then sleep on a condition
/// variable. `bump` wakes the sleepers (and skips the system call when there are none).
#[derive(Debug, Default)]
struct Signal {
    value: AtomicU64,
    sleepers: AtomicUsize,
    lock: Mutex<()>,
    cond: Condvar,
}

impl Signal {
    fn get(&self) -> u64 {
        self.value.load(Ordering::SeqCst)
    }

    fn bump(&self) {
        self.value.fetch_add(1, Ordering::SeqCst);
        if self.sleepers.load(Ordering::SeqCst) > 0 {
            // Taking the lock orders the notification after a sleeper's check of the value.
            let _g = self.lock.lock().unwrap_or_else(|e| e.into_inner());
            self.cond.notify_all();
        }
    }

    /// Waits until `done(value)`; returns the value.
    fn wait_until(&self, done: impl Fn(u64) -> bool) -> u64 {
        let start = Instant::now();
        loop {
            let v = self.get();
            if done(v) {
                return v;
            }
            if start.elapsed() > SPIN {
                break;
            }
            // Yield rather than spin: on a busy machine the thread we wait for may need
            // this core; on an idle one the yield returns at once.
            std::thread::yield_now();
        }
        let mut g = self.lock.lock().unwrap_or_else(|e| e.into_inner());
        self.sleepers.fetch_add(1, Ordering::SeqCst);
        let v = loop {
            let v = self.get();
            if done(v) {
                break v;
            }
            g = self.cond.wait(g).unwrap_or_else(|e| e.into_inner());
        };
        self.sleepers.fetch_sub(1, Ordering::SeqCst);
        v
    }
}

/// What the caller and the workers share.
#[derive(Debug, Default)]
struct Control {
    /// Calls so far: a worker runs its share once per increment.
    calls: Signal,
    /// Shares the workers have finished, in all.
    finished: Signal,
    shutdown: AtomicBool,
}

/// The slots and the threads that run them.
#[derive(Debug)]
pub(crate) struct Pool {
    pub slots: Arc<Vec<Mutex<Slot>>>,
    control: Arc<Control>,
    handles: Vec<JoinHandle<()>>,
    threads: usize,
}

fn run_share(slots: &[Mutex<Slot>], thread: usize, threads: usize) {
    for slot in slots.iter().skip(thread).step_by(threads) {
        lock(slot).run_guarded();
    }
}

impl Pool {
    /// A pool over `slots` with `threads` threads in all (the caller's included).
    pub(crate) fn new(slots: Vec<Slot>, threads: usize) -> std::io::Result<Pool> {
        let threads = threads.clamp(1, slots.len().max(1));
        let slots = Arc::new(slots.into_iter().map(Mutex::new).collect::<Vec<_>>());
        let control = Arc::new(Control::default());
        let mut pool = Pool {
            slots,
            control,
            handles: Vec::with_capacity(threads - 1),
            threads,
        };
        for w in 1..threads {
            let (slots, control) = (Arc::clone(&pool.slots), Arc::clone(&pool.control));
            let handle = std::thread::Builder::new()
                .name(format!("fidvr-env-{w}"))
                .spawn(move || {
                    let mut seen = 0;
                    loop {
                        seen = control.calls.wait_until(|v| v != seen);
                        if control.shutdown.load(Ordering::SeqCst) {
                            break;
                        }
                        // run_guarded catches a slot's panic; this one guards the rest, so
                        // that the caller is always told the share is done.
                        let _ = catch_unwind(AssertUnwindSafe(|| run_share(&slots, w, threads)));
                        control.finished.bump();
                    }
                });
            match handle {
                Ok(h) => pool.handles.push(h),
                // Dropping the pool stops the threads started so far.
                Err(e) => return Err(e),
            }
        }
        Ok(pool)
    }

    /// Threads in all.
    pub(crate) fn threads(&self) -> usize {
        self.threads
    }

    /// Runs every slot's job, in parallel; returns when all are done.
    pub(crate) fn run(&self) {
        let workers = self.handles.len() as u64;
        let target = self.control.finished.get() + workers;
        if workers > 0 {
            self.control.calls.bump();
        }
        run_share(&self.slots, 0, self.threads);
        if workers > 0 {
            self.control.finished.wait_until(|v| v >= target);
        }
    }
}

impl Drop for Pool {
    fn drop(&mut self) {
        self.control.shutdown.store(true, Ordering::SeqCst);
        self.control.calls.bump();
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}
