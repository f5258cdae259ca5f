//! A worker against a coordinator whose parameter version does not decode: the task comes
//! back as a task error naming the version (the coordinator's quorum then decides), and the
//! worker goes on serving.

mod common;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use common::{Script, JOB};
use proto::v1;

/// Answers as a coordinator would, except that its one parameter version is junk.
#[derive(Default)]
struct Junk {
    leased: AtomicBool,
}

impl Script for Junk {
    fn tasks(&self, _: &str) -> Vec<v1::Task> {
        if self.leased.swap(true, Ordering::SeqCst) {
            return Vec::new();
        }
        vec![v1::Task {
            job_id: JOB.into(),
            batch: 1,
            index: 0,
            version: 3,
            perturbation: Some(v1::Perturbation {
                direction: 0,
                sign: 1.0,
            }),
            scenario_id: "train/pf1/bus3".into(),
            ..Default::default()
        }]
    }

    fn version(&self) -> proto::Bytes {
        // A length-delimited field whose length runs past the end.
        proto::Bytes::from_static(b"\x0a\xff\x01junk")
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_undecodable_parameter_version_comes_back_as_the_tasks_error() {
    let (spec, info) = common::smoke();
    let mut served = common::serve(Arc::new(Junk::default()), &spec, &info).await;
    let r = served.next().await;
    assert_eq!((r.job_id.as_str(), r.batch, r.index), (JOB, 1, 0));
    assert!(
        r.error.contains("parameter version 3") && r.error.contains("not a parameter version"),
        "{}",
        r.error
    );
    // The worker is still serving: it stops cleanly when asked.
    assert!(!served.worker.is_finished());
    served.stop().await;
}
