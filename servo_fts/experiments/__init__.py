"""Running and evaluating experiments through the nodes.

* `launch`     - start nodes as child processes that die with their launcher (the one place).
* `experiment` - one scripted experiment against running or launched nodes, recorded.
* `campaign`   - the chapter-5 matrix through freshly launched nodes, one bag per run.
* `analyze`    - metrics, comparison tables and figures from bags.
"""
