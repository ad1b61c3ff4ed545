"""Child process of the loopback push test.

Run with HF_ENDPOINT / HF_TOKEN already in the environment, so huggingface_hub reads them at import
time exactly as it would in a user's shell. Usage: python _push_child.py ROOT REPO_ID TAG
"""

import sys

from huggingface_hub import repocard

# RepoCard.validate posts the card to a hard-coded public URL (huggingface.co/api/validate-yaml),
# which is unreachable here; the commit path still validates README.md against HF_ENDPOINT.
repocard.RepoCard.validate = lambda self, repo_type=None: None

from kisa_lerobot.data.hub import push_annotated_dataset  # noqa: E402

root, repo_id, tag = sys.argv[1:4]
print("URL", push_annotated_dataset(root, repo_id, private=True, tags=[tag]))
