# Exercises the sismic semantics the translator models: nested initial states, transitions
# from ancestors vs inner ones (inner-first), priorities, eventless chains, internal
# transitions, self-transitions with exit/entry actions, internal events (send), active(),
# if/else in actions, shallow (with default memory) and deep history, a final state inside a compound and one under the root.
statechart:
  name: semantics
  preamble: |
    a = False
    b = True
    c = False
  root state:
    name: root
    initial: outer
    states:
      - name: outer
        initial: mid
        on entry: a = not a
        transitions:
          - target: side
            event: go
          - event: toggle
            action: b = not b
          - target: outer
            event: reset
            action: c = False
          - target: away
            event: leave
        states:
          - name: outer_h
            type: deep history
          - name: mid
            initial: leaf1
            on exit: c = True
            transitions:
              - target: leaf2
                event: go
                guard: b
              - target: leaf3
                event: jump
                priority: low
              - target: leaf1
                event: jump
                guard: a and not c
                priority: high
            states:
              - name: mid_h
                type: shallow history
                memory: leaf2
              - name: leaf1
                transitions:
                  - target: leaf2
                    event: next
                  - event: ping
                    action: send('pong')
                  - target: leaf3
                    event: pong
                    guard: x
              - name: leaf2
                on entry: |
                  if a:
                      b = False
                  else:
                      b = True
                transitions:
                  - target: leaf3
                    guard: not b
                  - target: leaf1
                    event: next
              - name: leaf3
                on entry: send('tick')
                transitions:
                  - target: leaf1
                    event: tick
                    guard: active('outer') and y
                  - target: inner_done
                    event: tick
                    guard: not y
              - name: inner_done
                type: final
          - name: side
            on entry: c = not c
            transitions:
              - target: side
                event: again
                guard: c or x
              - target: mid
                event: back
              - target: mid_h
                event: hist
                guard: not x
              - target: leaf2
                guard: y and not c
      - name: away
        transitions:
          - target: outer_h
            event: return
      - name: end
        type: final
    transitions:
      - target: end
        event: quit
        guard: y and x
