# An example of an explicit graph: [observer, observed] pairs, agent 0 is the leader and observes
# nobody. This one has a follower cycle 1 -> 2 -> 3 -> 1 (slow, see method.md F11).
edges:
  - [1, 0]
  - [2, 1]
  - [3, 2]
  - [1, 3]
