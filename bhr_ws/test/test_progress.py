"""Following nodes by their ``~/progress`` topic: which lines the demo prints, and the latched topic itself."""

from __future__ import annotations

from dataclasses import dataclass, field

from std_msgs.msg import String

from bhr_driver.node_utils import PROGRESS_QOS
from bhr_ws.graph import DomainLease, MessageCollector, Probe
from bhr_ws.imitate import milestone_text, plan_budget
from bhr_ws.pipeline import BABBLER_MILESTONES, EXPLORER_MILESTONES, LEARNER_MILESTONES
from bhr_ws.progress import ProgressRelay, progress_topic


@dataclass
class FakeStream:
    """Stands in for a subscription's collector: String messages as they arrive."""

    messages: list[String] = field(default_factory=list)

    def send(self, *lines: str) -> None:
        self.messages += [String(data=line) for line in lines]


def test_only_the_milestones_are_printed_once_each_with_the_prefix():
    stream, printed = FakeStream(), []
    relay = ProgressRelay(stream, BABBLER_MILESTONES, printed.append, "  babbler (independent): ")
    stream.send("babbling r_shoulder_pitch, ...: design independent; waiting for joint_states", "trial 1/16")
    relay.poll()
    stream.send("trial 2/16, ETA 40 s wall", "initial pose r_elbow +0.100 rad")
    relay.poll()
    relay.poll()  # nothing new: nothing printed twice
    stream.send("babbling done; returning to the initial pose (8 steps)", "back at the initial pose after 80.1 s")
    relay.poll()
    assert printed == [
        "  babbler (independent): trial 1/16",
        "  babbler (independent): trial 2/16, ETA 40 s wall",
        "  babbler (independent): babbling done; returning to the initial pose (8 steps)",
    ]


def test_the_explorer_and_learner_lines_the_demo_prints():
    stream, printed = FakeStream(), []
    explorer = ProgressRelay(stream, EXPLORER_MILESTONES, printed.append, "  explorer: ")
    stream.send(
        "exploring from [0.0, 0.0] deg: 30 poses, about 200 s (node clock)",
        "pose 1/30, ETA 190 s",
        "r_elbow: min stop at -52.0 deg (load -0.95, high for 0.08 s); backed off, exploring it in [-50.0, 90.0] deg",
        "exploration finished; limits (deg) written to /run/limits.yaml: r_elbow [-52.0 stop, 90.0 software]",
    )
    explorer.poll()
    assert [line.removeprefix("  explorer: ")[:20] for line in printed] == [
        "pose 1/30, ETA 190 s",
        "r_elbow: min stop at",
        "exploration finished",
    ]
    stream, printed = FakeStream(), []
    learner = ProgressRelay(stream, LEARNER_MILESTONES, printed.append)
    stream.send("stage 1: 1234 rows", "learning: 3/50 (6 %)", "learning: 5/50 (10 %)", "epoch 200, loss 0.1")
    stream.send("epoch 250, loss 0.09", "training succeeded: stage 1: limbs [1, 3, 5] [2, 4, 6]")
    learner.poll()
    assert printed == ["stage 1: 1234 rows", "learning: 5/50 (10 %)", "epoch 200, loss 0.1"]


def test_the_imitators_plan_and_milestones_in_wall_seconds():
    plan = "4 motions: push (30 steps), pull (30 steps); 15.0 s of commands; retargeting residual 3.1 px; ..."
    assert plan_budget(plan, speed=2.0) == (4, (15.0 + 4 * 8.0) / 2.0)
    assert plan_budget("motion 1/4 push: 30 steps", 2.0) is None
    text = "motion 2/4 pull: 30 steps, approach 1.2 s + settle 0.5 s; ETA 60 s"
    assert (
        milestone_text(text, speed=2.0) == "motion 2/4 pull: 30 steps, approach 1.2 s + settle 0.5 s (about 30 s left)"
    )
    assert milestone_text("all motions done; waiting for the last camera frames", 2.0).startswith("all motions done")
    assert milestone_text("arms decoupled (effects): ...", 2.0) is None


def test_a_late_subscriber_still_gets_the_latched_milestones():
    lease = DomainLease()
    probe = Probe(lease.domain_id, name="progress_test")
    try:
        assert progress_topic("babbler", "/bhr2") == "/bhr2/babbler/progress"
        topic = progress_topic("babbler_study")
        assert topic == "/babbler_study/progress"
        publisher = probe.node.create_publisher(String, topic, PROGRESS_QOS)
        for line in ("waiting for joint_states", "trial 1/3", "trial 2/3"):
            publisher.publish(String(data=line))
        printed: list[str] = []
        relay = ProgressRelay.follow(probe, "babbler_study", BABBLER_MILESTONES, printed.append)
        assert isinstance(relay.received, MessageCollector)
        relay.received.wait(3, timeout=15)
        relay.poll()
        assert printed == ["trial 1/3", "trial 2/3"]
    finally:
        probe.close()
        lease.release()
