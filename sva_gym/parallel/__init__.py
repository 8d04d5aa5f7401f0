"""Collection in parallel: jobs, process-pool and Ray backends, a policy server, resumable run directories."""

from sva_gym.parallel.jobs import JobOutput, JobSpec, SearchSettings, make_jobs, run_job
from sva_gym.parallel.policy_server import PolicyServer
from sva_gym.parallel.run_dir import RunSummary, run_jobs

__all__ = [
    "JobOutput",
    "JobSpec",
    "PolicyServer",
    "RunSummary",
    "SearchSettings",
    "make_jobs",
    "run_job",
    "run_jobs",
]
