# Wording-robustness evaluation set (issue 12). NEVER used for training.
# Each entry: a sentence in free wording, written by hand, and the structured prompt it means
# (prosim.prompts.ScenePrompts, agents by scene id). `scene` is PATH#scenario_id relative to the
# real-data root (PROSIM_TEST_DATA, default ../shared/data) or embedded#N (the packaged scenes).
# <A_i> is scene.agents[i], <ego> the SDC. Times are seconds after the current step.
# The prompts follow the scene's logged behaviour (checked by tests/eval/test_text_set.py).
version: 1
entries:
- id: fw001
  scene: womd/motion_data_one_scenario.tfrecord#637f20cafde22ff8
  text: <ego> should stay put and not move at all during the scenario.
  features: [ego, synonym]
  prompt:
    scenario_id: 637f20cafde22ff8
    agents:
    - agent: '2406'
      actions:
      - {tag: Parked, t_start: 0.0, t_end: 8.0}
    interactions: []
- id: fw002
  scene: womd/motion_data_one_scenario.tfrecord#637f20cafde22ff8
  text: <A20> brakes gently for almost four seconds and then sits stopped for the rest of the scene.
  features: [relative-time, synonym]
  prompt:
    scenario_id: 637f20cafde22ff8
    agents:
    - agent: '1641'
      actions:
      - {tag: Decelerate, t_start: 0.0, t_end: 3.7}
      - {tag: Stopping, t_start: 4.0, t_end: 8.0}
    interactions: []
- id: fw003
  scene: womd/motion_data_one_scenario.tfrecord#637f20cafde22ff8
  text: After roughly one and a half seconds, <A18> begins to brake and keeps braking until the six-second mark.
  features: [relative-time, word-order]
  prompt:
    scenario_id: 637f20cafde22ff8
    agents:
    - agent: '1630'
      actions:
      - {tag: Decelerate, t_start: 1.5, t_end: 6.0}
    interactions: []
- id: fw004
  scene: womd/motion_data_one_scenario.tfrecord#637f20cafde22ff8
  text: '<A23> and <A20> both end up standing still: <A23> from about 1.7 s onward, <A20> from 4 s.'
  features: [multi-agent, synonym]
  prompt:
    scenario_id: 637f20cafde22ff8
    agents:
    - agent: '1646'
      actions:
      - {tag: Stopping, t_start: 1.7, t_end: 8.0}
    - agent: '1641'
      actions:
      - {tag: Stopping, t_start: 4.0, t_end: 8.0}
    interactions: []
- id: fw005
  scene: womd/motion_data_one_scenario.tfrecord#637f20cafde22ff8
  text: Keep <A40> cruising at an unchanged pace in its own lane for all eight seconds.
  features: [synonym]
  prompt:
    scenario_id: 637f20cafde22ff8
    agents:
    - agent: '1670'
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
      - {tag: KeepLane, t_start: 0.0, t_end: 8.0}
    interactions: []
- id: fw006
  scene: womd/motion_data_one_scenario.tfrecord#637f20cafde22ff8
  text: <A45> tails <A40> the entire time.
  features: [interaction, multi-agent, synonym]
  prompt:
    scenario_id: 637f20cafde22ff8
    agents: []
    interactions:
    - {tag: Following, agents: ['1678', '1670'], t_start: 0.0, t_end: 8.0}
- id: fw007
  scene: womd/motion_data_one_scenario.tfrecord#637f20cafde22ff8
  text: Over the first 3.7 seconds, the car behind <A17>, namely <A21>, stays on its bumper.
  features: [interaction, multi-agent, synonym, word-order]
  prompt:
    scenario_id: 637f20cafde22ff8
    agents: []
    interactions:
    - {tag: Following, agents: ['1644', '1629'], t_start: 0.0, t_end: 3.7}
- id: fw008
  scene: womd/motion_data_one_scenario.tfrecord#637f20cafde22ff8
  text: <A21> gets past <A18> between half a second and five and a half seconds in.
  features: [interaction, multi-agent, relative-time, synonym]
  prompt:
    scenario_id: 637f20cafde22ff8
    agents: []
    interactions:
    - {tag: ByPassing, agents: ['1644', '1630'], t_start: 0.5, t_end: 5.5}
- id: fw009
  scene: womd/motion_data_one_scenario.tfrecord#637f20cafde22ff8
  text: The pedestrians <A69> and <A72> keep walking straight ahead at the same pace the whole time.
  features: [multi-agent, synonym]
  prompt:
    scenario_id: 637f20cafde22ff8
    agents:
    - agent: '2313'
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
      - {tag: Straight, t_start: 0.0, t_end: 8.0}
    - agent: '2320'
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
      - {tag: Straight, t_start: 0.0, t_end: 8.0}
    interactions: []
- id: fw010
  scene: womd/motion_data_one_scenario.tfrecord#637f20cafde22ff8
  text: Make the cyclist <A80> ease off during the opening 2.8 seconds.
  features: [synonym]
  prompt:
    scenario_id: 637f20cafde22ff8
    agents:
    - agent: '2402'
      actions:
      - {tag: Decelerate, t_start: 0.0, t_end: 2.8}
    interactions: []
- id: fw011
  scene: womd/motion_data_one_scenario.tfrecord#637f20cafde22ff8
  text: <A22> picks up speed from 1.5 s to about 3 s, cruises, and then slows in the final two seconds.
  features: [relative-time, synonym]
  prompt:
    scenario_id: 637f20cafde22ff8
    agents:
    - agent: '1645'
      actions:
      - {tag: Accelerate, t_start: 1.5, t_end: 3.0}
      - {tag: KeepSpeed, t_start: 3.0, t_end: 6.0}
      - {tag: Decelerate, t_start: 6.0, t_end: 8.0}
    interactions: []
- id: fw012
  scene: womd/motion_data_one_scenario.tfrecord#637f20cafde22ff8
  text: Vehicles <A0>, <A1> and <A2> stay parked.
  features: [multi-agent, no-time]
  prompt:
    scenario_id: 637f20cafde22ff8
    agents:
    - agent: '1580'
      actions:
      - {tag: Parked, t_start: 0.0, t_end: 8.0}
    - agent: '1584'
      actions:
      - {tag: Parked, t_start: 0.0, t_end: 8.0}
    - agent: '1587'
      actions:
      - {tag: Parked, t_start: 0.0, t_end: 8.0}
    interactions: []
- id: fw013
  scene: womd/womd_scenario_input.tfrecord#ee519cf571686d19
  text: <ego>, go straight for a bit under five seconds and then hang a right.
  features: [ego, relative-time, synonym]
  prompt:
    scenario_id: ee519cf571686d19
    agents:
    - agent: '2893'
      actions:
      - {tag: Straight, t_start: 0.0, t_end: 4.8}
      - {tag: RightTurn, t_start: 4.8, t_end: 8.0}
    interactions: []
- id: fw014
  scene: womd/womd_scenario_input.tfrecord#ee519cf571686d19
  text: Turn right with <ego> during the last three seconds, holding its speed.
  features: [ego, relative-time, word-order]
  prompt:
    scenario_id: ee519cf571686d19
    agents:
    - agent: '2893'
      actions:
      - {tag: RightTurn, t_start: 5.0, t_end: 8.0}
      - {tag: KeepSpeed, t_start: 5.0, t_end: 8.0}
    interactions: []
- id: fw015
  scene: womd/womd_scenario_input.tfrecord#ee519cf571686d19
  text: The pedestrian <A8> walks straight, then curves to the right from 2.6 s until 6.8 s.
  features: [synonym]
  prompt:
    scenario_id: ee519cf571686d19
    agents:
    - agent: '2647'
      actions:
      - {tag: Straight, t_start: 0.0, t_end: 2.5}
      - {tag: RightTurn, t_start: 2.6, t_end: 6.8}
    interactions: []
- id: fw016
  scene: womd/womd_scenario_input.tfrecord#ee519cf571686d19
  text: <A18> brakes a little between 2.6 and 4.4 seconds and speeds back up from 5 to 6.5 seconds.
  features: [synonym]
  prompt:
    scenario_id: ee519cf571686d19
    agents:
    - agent: '625'
      actions:
      - {tag: Decelerate, t_start: 2.6, t_end: 4.4}
      - {tag: Accelerate, t_start: 5.0, t_end: 6.5}
    interactions: []
- id: fw017
  scene: womd/womd_scenario_input.tfrecord#ee519cf571686d19
  text: Let <A26> gather speed while swinging right during its first few seconds.
  features: [relative-time, synonym]
  prompt:
    scenario_id: ee519cf571686d19
    agents:
    - agent: '635'
      actions:
      - {tag: Accelerate, t_start: 0.0, t_end: 3.5}
      - {tag: RightTurn, t_start: 0.0, t_end: 3.5}
    interactions: []
- id: fw018
  scene: womd/womd_scenario_input.tfrecord#ee519cf571686d19
  text: <A13> walks straight for about three seconds and turns right afterwards.
  features: [relative-time]
  prompt:
    scenario_id: ee519cf571686d19
    agents:
    - agent: '2652'
      actions:
      - {tag: Straight, t_start: 0.0, t_end: 3.0}
      - {tag: RightTurn, t_start: 3.0, t_end: 8.0}
    interactions: []
- id: fw019
  scene: womd/womd_scenario_input.tfrecord#ee519cf571686d19
  text: <A114> and <A119> both pull up and remain halted almost immediately.
  features: [multi-agent, relative-time, synonym]
  prompt:
    scenario_id: ee519cf571686d19
    agents:
    - agent: '822'
      actions:
      - {tag: Stopping, t_start: 0.5, t_end: 8.0}
    - agent: '828'
      actions:
      - {tag: Stopping, t_start: 0.5, t_end: 8.0}
    interactions: []
- id: fw020
  scene: womd/womd_scenario_input.tfrecord#ee519cf571686d19
  text: Keep <A_17> parked for the opening 3.8 seconds.
  features: [underscore-ref]
  prompt:
    scenario_id: ee519cf571686d19
    agents:
    - agent: '624'
      actions:
      - {tag: Parked, t_start: 0.0, t_end: 3.8}
    interactions: []
- id: fw021
  scene: womd/womd_scenario_input.tfrecord#ee519cf571686d19
  text: <A7> stays stationary until about 3.5 seconds and then comes to a standstill for the rest of the time.
  features: [relative-time, synonym]
  prompt:
    scenario_id: ee519cf571686d19
    agents:
    - agent: '2646'
      actions:
      - {tag: Parked, t_start: 0.0, t_end: 3.5}
      - {tag: Stopping, t_start: 3.5, t_end: 8.0}
    interactions: []
- id: fw022
  scene: womd/womd_scenario_input.tfrecord#ee519cf571686d19
  text: The pedestrians <A2>, <A232> and <A234> all stroll at an even pace from beginning to end.
  features: [multi-agent, synonym]
  prompt:
    scenario_id: ee519cf571686d19
    agents:
    - agent: '2641'
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
    - agent: '2690'
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
    - agent: '2694'
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
    interactions: []
- id: fw023
  scene: womd/womd_scenario_input.tfrecord#ee519cf571686d19
  text: Bring pedestrian <A44> to a halt from 2.3 s to 6.3 s.
  features: [synonym]
  prompt:
    scenario_id: ee519cf571686d19
    agents:
    - agent: '2757'
      actions:
      - {tag: Stopping, t_start: 2.3, t_end: 6.3}
    interactions: []
- id: fw024
  scene: womd_json/womd_1530750699bc7c73.json#1530750699bc7c73
  text: <ego> speeds up for a couple of seconds, brakes from 2.7 s, sits at a stop between 4.5 and 6.4 s and pulls away again
    in the last second.
  features: [ego, relative-time, synonym]
  prompt:
    scenario_id: 1530750699bc7c73
    agents:
    - agent: '2499'
      actions:
      - {tag: Accelerate, t_start: 0.0, t_end: 2.0}
      - {tag: Decelerate, t_start: 2.7, t_end: 4.4}
      - {tag: Stopping, t_start: 4.5, t_end: 6.4}
      - {tag: Accelerate, t_start: 7.0, t_end: 8.0}
    interactions: []
- id: fw025
  scene: womd_json/womd_1530750699bc7c73.json#1530750699bc7c73
  text: I want <ego> to come to a stop at about four and a half seconds and stay there until 6.4 s.
  features: [ego, relative-time, word-order]
  prompt:
    scenario_id: 1530750699bc7c73
    agents:
    - agent: '2499'
      actions:
      - {tag: Stopping, t_start: 4.5, t_end: 6.4}
    interactions: []
- id: fw026
  scene: womd_json/womd_1530750699bc7c73.json#1530750699bc7c73
  text: <A13> sits still for the first second and a half, then accelerates from 2.2 to 4 seconds.
  features: [relative-time, synonym]
  prompt:
    scenario_id: 1530750699bc7c73
    agents:
    - agent: '664'
      actions:
      - {tag: Parked, t_start: 0.0, t_end: 1.5}
      - {tag: Accelerate, t_start: 2.2, t_end: 4.0}
    interactions: []
- id: fw027
  scene: womd_json/womd_1530750699bc7c73.json#1530750699bc7c73
  text: Between 5.6 and 7.7 seconds <A13> should lose speed.
  features: [synonym, word-order]
  prompt:
    scenario_id: 1530750699bc7c73
    agents:
    - agent: '664'
      actions:
      - {tag: Decelerate, t_start: 5.6, t_end: 7.7}
    interactions: []
- id: fw028
  scene: womd_json/womd_1530750699bc7c73.json#1530750699bc7c73
  text: <A56> turns left from 1.6 s to 5.4 s; <A60> does the same from 0.8 s to 3.7 s.
  features: [multi-agent, word-order]
  prompt:
    scenario_id: 1530750699bc7c73
    agents:
    - agent: '2457'
      actions:
      - {tag: LeftTurn, t_start: 1.6, t_end: 5.4}
    - agent: '2475'
      actions:
      - {tag: LeftTurn, t_start: 0.8, t_end: 3.7}
    interactions: []
- id: fw029
  scene: womd_json/womd_1530750699bc7c73.json#1530750699bc7c73
  text: Keep <A39> in its lane at a steady speed throughout.
  features: [synonym]
  prompt:
    scenario_id: 1530750699bc7c73
    agents:
    - agent: '694'
      actions:
      - {tag: KeepLane, t_start: 0.0, t_end: 8.0}
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
    interactions: []
- id: fw030
  scene: womd_json/womd_1530750699bc7c73.json#1530750699bc7c73
  text: Parked cars <A14>, <A36> and <A42> don't budge for the first four seconds.
  features: [multi-agent, synonym]
  prompt:
    scenario_id: 1530750699bc7c73
    agents:
    - agent: '665'
      actions:
      - {tag: Parked, t_start: 0.0, t_end: 4.0}
    - agent: '690'
      actions:
      - {tag: Parked, t_start: 0.0, t_end: 4.0}
    - agent: '698'
      actions:
      - {tag: Parked, t_start: 0.0, t_end: 4.0}
    interactions: []
- id: fw031
  scene: womd_json/womd_1530750699bc7c73.json#1530750699bc7c73
  text: <A32> halts shortly after the start and remains stopped.
  features: [relative-time, synonym]
  prompt:
    scenario_id: 1530750699bc7c73
    agents:
    - agent: '685'
      actions:
      - {tag: Stopping, t_start: 1.0, t_end: 8.0}
    interactions: []
- id: fw032
  scene: womd_json/womd_1530750699bc7c73.json#1530750699bc7c73
  text: <A23> drives straight without changing speed for about seven seconds.
  features: [relative-time, synonym]
  prompt:
    scenario_id: 1530750699bc7c73
    agents:
    - agent: '674'
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 7.0}
      - {tag: Straight, t_start: 0.0, t_end: 7.0}
    interactions: []
- id: fw033
  scene: womd_json/womd_1530750699bc7c73.json#1530750699bc7c73
  text: For the first four seconds the car <A17> stays where it is parked.
  features: [word-order]
  prompt:
    scenario_id: 1530750699bc7c73
    agents:
    - agent: '668'
      actions:
      - {tag: Parked, t_start: 0.0, t_end: 4.0}
    interactions: []
- id: fw034
  scene: womd_json/womd_1530750699bc7c73.json#1530750699bc7c73
  text: <A16> is parked to begin with and is standing in place from about two seconds until the end.
  features: [relative-time, synonym]
  prompt:
    scenario_id: 1530750699bc7c73
    agents:
    - agent: '667'
      actions:
      - {tag: Parked, t_start: 0.0, t_end: 1.5}
      - {tag: Stopping, t_start: 2.0, t_end: 8.0}
    interactions: []
- id: fw035
  scene: womd_json/womd_cc2fe8ffca78e076.json#cc2fe8ffca78e076
  text: <A31> speeds up from one second to about four and a half seconds while making a right turn after 2.5 s.
  features: [relative-time]
  prompt:
    scenario_id: cc2fe8ffca78e076
    agents:
    - agent: '1912'
      actions:
      - {tag: Accelerate, t_start: 1.0, t_end: 4.4}
      - {tag: RightTurn, t_start: 2.5, t_end: 8.0}
    interactions: []
- id: fw036
  scene: womd_json/womd_cc2fe8ffca78e076.json#cc2fe8ffca78e076
  text: <A33> swings left in the first three seconds and continues straight afterwards.
  features: [relative-time, synonym]
  prompt:
    scenario_id: cc2fe8ffca78e076
    agents:
    - agent: '1915'
      actions:
      - {tag: LeftTurn, t_start: 0.0, t_end: 3.0}
      - {tag: Straight, t_start: 3.0, t_end: 8.0}
    interactions: []
- id: fw037
  scene: womd_json/womd_cc2fe8ffca78e076.json#cc2fe8ffca78e076
  text: <A32> lets off the gas from 1.8 s until roughly 7 s, staying in its lane.
  features: [synonym]
  prompt:
    scenario_id: cc2fe8ffca78e076
    agents:
    - agent: '1914'
      actions:
      - {tag: Decelerate, t_start: 1.8, t_end: 7.0}
      - {tag: KeepLane, t_start: 1.8, t_end: 7.0}
    interactions: []
- id: fw038
  scene: womd_json/womd_cc2fe8ffca78e076.json#cc2fe8ffca78e076
  text: <A31> gives way to <A32> in the first two seconds.
  features: [interaction, multi-agent, synonym]
  prompt:
    scenario_id: cc2fe8ffca78e076
    agents: []
    interactions:
    - {tag: Yielding, agents: ['1912', '1914'], t_start: 0.0, t_end: 2.0}
- id: fw039
  scene: womd_json/womd_cc2fe8ffca78e076.json#cc2fe8ffca78e076
  text: <A44> follows <A31> for a little over three seconds from the start.
  features: [interaction, multi-agent, relative-time]
  prompt:
    scenario_id: cc2fe8ffca78e076
    agents: []
    interactions:
    - {tag: Following, agents: ['1936', '1912'], t_start: 0.0, t_end: 3.2}
- id: fw040
  scene: womd_json/womd_cc2fe8ffca78e076.json#cc2fe8ffca78e076
  text: <A48> trails behind <A44> until about six seconds, then hits the accelerator.
  features: [interaction, multi-agent, relative-time, synonym]
  prompt:
    scenario_id: cc2fe8ffca78e076
    agents:
    - agent: '1949'
      actions:
      - {tag: Accelerate, t_start: 6.0, t_end: 8.0}
    interactions:
    - {tag: Following, agents: ['1949', '1936'], t_start: 0.0, t_end: 6.0}
- id: fw041
  scene: womd_json/womd_cc2fe8ffca78e076.json#cc2fe8ffca78e076
  text: Both <A60> and <A62> quicken their pace around the one-second mark and then keep an even pace from about two seconds
    on.
  features: [multi-agent, relative-time, synonym]
  prompt:
    scenario_id: cc2fe8ffca78e076
    agents:
    - agent: '4571'
      actions:
      - {tag: Accelerate, t_start: 0.7, t_end: 2.0}
      - {tag: KeepSpeed, t_start: 2.0, t_end: 8.0}
    - agent: '4573'
      actions:
      - {tag: Accelerate, t_start: 0.7, t_end: 2.0}
      - {tag: KeepSpeed, t_start: 2.0, t_end: 8.0}
    interactions: []
- id: fw042
  scene: womd_json/womd_cc2fe8ffca78e076.json#cc2fe8ffca78e076
  text: <A59> walks steadily and stops at about five and a half seconds.
  features: [relative-time]
  prompt:
    scenario_id: cc2fe8ffca78e076
    agents:
    - agent: '4570'
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 5.5}
      - {tag: Stopping, t_start: 5.5, t_end: 8.0}
    interactions: []
- id: fw043
  scene: womd_json/womd_cc2fe8ffca78e076.json#cc2fe8ffca78e076
  text: <A52> stays parked for a little over four seconds.
  features: [relative-time]
  prompt:
    scenario_id: cc2fe8ffca78e076
    agents:
    - agent: '1961'
      actions:
      - {tag: Parked, t_start: 0.0, t_end: 4.2}
    interactions: []
- id: fw044
  scene: womd_json/womd_cc2fe8ffca78e076.json#cc2fe8ffca78e076
  text: Pedestrians <A3>, <A4>, <A5> and <A6> keep walking straight at constant speed.
  features: [multi-agent, no-time]
  prompt:
    scenario_id: cc2fe8ffca78e076
    agents:
    - agent: '4640'
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
      - {tag: Straight, t_start: 0.0, t_end: 8.0}
    - agent: '4643'
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
      - {tag: Straight, t_start: 0.0, t_end: 8.0}
    - agent: '4647'
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
      - {tag: Straight, t_start: 0.0, t_end: 8.0}
    - agent: '4657'
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
      - {tag: Straight, t_start: 0.0, t_end: 8.0}
    interactions: []
- id: fw045
  scene: womd_json/womd_cc2fe8ffca78e076.json#cc2fe8ffca78e076
  text: <A39> stops almost at once and stays stopped.
  features: [relative-time]
  prompt:
    scenario_id: cc2fe8ffca78e076
    agents:
    - agent: '1924'
      actions:
      - {tag: Stopping, t_start: 0.5, t_end: 8.0}
    interactions: []
- id: fw046
  scene: womd_json/womd_cc2fe8ffca78e076.json#cc2fe8ffca78e076
  text: Up to about 4.5 seconds the pedestrian <A61> keeps walking at the same pace; after that it stands still until nearly
    the end.
  features: [relative-time, word-order]
  prompt:
    scenario_id: cc2fe8ffca78e076
    agents:
    - agent: '4572'
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 4.5}
      - {tag: Stopping, t_start: 5.0, t_end: 7.9}
    interactions: []
- id: fw047
  scene: gpudrive_json/tfrecord-00000-of-01000_4.json#db4edc9bd0c9d18c
  text: <ego> cruises straight down its lane at a constant speed for the whole run.
  features: [ego, synonym]
  prompt:
    scenario_id: db4edc9bd0c9d18c
    agents:
    - agent: '285'
      actions:
      - {tag: KeepLane, t_start: 0.0, t_end: 8.0}
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
      - {tag: Straight, t_start: 0.0, t_end: 8.0}
    interactions: []
- id: fw048
  scene: gpudrive_json/tfrecord-00000-of-01000_4.json#db4edc9bd0c9d18c
  text: The self-driving car <ego> stays behind <A1> for the first five and a half seconds.
  features: [ego, interaction, multi-agent, synonym]
  prompt:
    scenario_id: db4edc9bd0c9d18c
    agents: []
    interactions:
    - {tag: Following, agents: ['285', '1'], t_start: 0.0, t_end: 5.5}
- id: fw049
  scene: gpudrive_json/tfrecord-00000-of-01000_4.json#db4edc9bd0c9d18c
  text: <A3> tails the ego vehicle <ego> throughout.
  features: [ego, interaction, multi-agent, synonym]
  prompt:
    scenario_id: db4edc9bd0c9d18c
    agents: []
    interactions:
    - {tag: Following, agents: ['3', '285'], t_start: 0.0, t_end: 8.0}
- id: fw050
  scene: gpudrive_json/tfrecord-00000-of-01000_4.json#db4edc9bd0c9d18c
  text: <A1> cruises, begins braking at about four seconds and is stationary from 5.7 s until 7.5 s.
  features: [relative-time, synonym]
  prompt:
    scenario_id: db4edc9bd0c9d18c
    agents:
    - agent: '1'
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 4.0}
      - {tag: Decelerate, t_start: 4.2, t_end: 5.6}
      - {tag: Stopping, t_start: 5.7, t_end: 7.5}
    interactions: []
- id: fw051
  scene: gpudrive_json/tfrecord-00000-of-01000_4.json#db4edc9bd0c9d18c
  text: <A40> accelerates over the first 2.4 seconds while turning right, and speeds up again after 4.3 s.
  features: []
  prompt:
    scenario_id: db4edc9bd0c9d18c
    agents:
    - agent: '58'
      actions:
      - {tag: Accelerate, t_start: 0.0, t_end: 2.4}
      - {tag: RightTurn, t_start: 0.0, t_end: 2.4}
      - {tag: Accelerate, t_start: 4.3, t_end: 8.0}
    interactions: []
- id: fw052
  scene: gpudrive_json/tfrecord-00000-of-01000_4.json#db4edc9bd0c9d18c
  text: <A47> slows steadily for about five seconds until it stops.
  features: [relative-time]
  prompt:
    scenario_id: db4edc9bd0c9d18c
    agents:
    - agent: '67'
      actions:
      - {tag: Decelerate, t_start: 0.0, t_end: 5.0}
      - {tag: Stopping, t_start: 5.0, t_end: 8.0}
    interactions: []
- id: fw053
  scene: gpudrive_json/tfrecord-00000-of-01000_4.json#db4edc9bd0c9d18c
  text: <A25>, <A27> and <A49> remain stopped after the four-second mark.
  features: [multi-agent, relative-time]
  prompt:
    scenario_id: db4edc9bd0c9d18c
    agents:
    - agent: '29'
      actions:
      - {tag: Stopping, t_start: 4.0, t_end: 8.0}
    - agent: '34'
      actions:
      - {tag: Stopping, t_start: 4.0, t_end: 8.0}
    - agent: '70'
      actions:
      - {tag: Stopping, t_start: 4.0, t_end: 8.0}
    interactions: []
- id: fw054
  scene: gpudrive_json/tfrecord-00000-of-01000_4.json#db4edc9bd0c9d18c
  text: For eight seconds the cyclist <A79> holds its lane and its speed.
  features: [word-order]
  prompt:
    scenario_id: db4edc9bd0c9d18c
    agents:
    - agent: '284'
      actions:
      - {tag: KeepLane, t_start: 0.0, t_end: 8.0}
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
    interactions: []
- id: fw055
  scene: gpudrive_json/tfrecord-00000-of-01000_4.json#db4edc9bd0c9d18c
  text: <A16> rides behind the cyclist <A79> during the entire scene.
  features: [interaction, multi-agent, synonym]
  prompt:
    scenario_id: db4edc9bd0c9d18c
    agents: []
    interactions:
    - {tag: Following, agents: ['18', '284'], t_start: 0.0, t_end: 8.0}
- id: fw056
  scene: gpudrive_json/tfrecord-00000-of-01000_4.json#db4edc9bd0c9d18c
  text: <A68> slows from 2.3 to 4.1 s and otherwise walks at the same pace.
  features: [synonym]
  prompt:
    scenario_id: db4edc9bd0c9d18c
    agents:
    - agent: '131'
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 2.2}
      - {tag: Decelerate, t_start: 2.3, t_end: 4.1}
      - {tag: KeepSpeed, t_start: 4.2, t_end: 8.0}
    interactions: []
- id: fw057
  scene: gpudrive_json/tfrecord-00000-of-01000_4.json#db4edc9bd0c9d18c
  text: <A50> turns right from around one second to seven seconds while picking up speed at the start.
  features: [relative-time]
  prompt:
    scenario_id: db4edc9bd0c9d18c
    agents:
    - agent: '71'
      actions:
      - {tag: RightTurn, t_start: 1.0, t_end: 7.0}
      - {tag: Accelerate, t_start: 0.0, t_end: 2.0}
    interactions: []
- id: fw058
  scene: gpudrive_json/tfrecord-00000-of-01000_4.json#db4edc9bd0c9d18c
  text: 'Traffic behind: <A79> follows <A3>, and <A3> follows <ego>, for seven seconds.'
  features: [ego, interaction, multi-agent, word-order]
  prompt:
    scenario_id: db4edc9bd0c9d18c
    agents: []
    interactions:
    - {tag: Following, agents: ['284', '3'], t_start: 0.0, t_end: 7.0}
    - {tag: Following, agents: ['3', '285'], t_start: 0.0, t_end: 7.0}
- id: fw059
  scene: embedded#0
  text: <ego> goes straight through at an unchanged speed.
  features: [ego, no-time]
  prompt:
    scenario_id: sumo-s2024-j000000-intersection-w0
    agents:
    - agent: veh_21
      actions:
      - {tag: Straight, t_start: 0.0, t_end: 8.0}
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
    interactions: []
- id: fw060
  scene: embedded#0
  text: <A9> slows down right away and comes to a complete stop at about 3.4 s.
  features: [relative-time]
  prompt:
    scenario_id: sumo-s2024-j000000-intersection-w0
    agents:
    - agent: veh_23
      actions:
      - {tag: Decelerate, t_start: 0.0, t_end: 3.3}
      - {tag: Stopping, t_start: 3.4, t_end: 8.0}
    interactions: []
- id: fw061
  scene: embedded#0
  text: Once about seven seconds have passed, <A4>, <A11> and <A12> start moving off.
  features: [multi-agent, relative-time, word-order]
  prompt:
    scenario_id: sumo-s2024-j000000-intersection-w0
    agents:
    - agent: veh_14
      actions:
      - {tag: Accelerate, t_start: 7.0, t_end: 8.0}
    - agent: veh_16
      actions:
      - {tag: Accelerate, t_start: 7.0, t_end: 8.0}
    - agent: veh_19
      actions:
      - {tag: Accelerate, t_start: 7.0, t_end: 8.0}
    interactions: []
- id: fw062
  scene: embedded#0
  text: <A4>, <A11> and <A12> sit parked until almost seven seconds.
  features: [multi-agent, relative-time]
  prompt:
    scenario_id: sumo-s2024-j000000-intersection-w0
    agents:
    - agent: veh_14
      actions:
      - {tag: Parked, t_start: 0.0, t_end: 6.9}
    - agent: veh_16
      actions:
      - {tag: Parked, t_start: 0.0, t_end: 6.9}
    - agent: veh_19
      actions:
      - {tag: Parked, t_start: 0.0, t_end: 6.9}
    interactions: []
- id: fw063
  scene: embedded#0
  text: The bike <A7> keeps its speed for four and a half seconds and then brakes.
  features: [relative-time]
  prompt:
    scenario_id: sumo-s2024-j000000-intersection-w0
    agents:
    - agent: bike_5
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 4.5}
      - {tag: Decelerate, t_start: 4.5, t_end: 8.0}
    interactions: []
- id: fw064
  scene: embedded#0
  text: <A24> gets ahead of <A21> by passing it from 1.6 to 4.9 seconds.
  features: [interaction, multi-agent, synonym]
  prompt:
    scenario_id: sumo-s2024-j000000-intersection-w0
    agents: []
    interactions:
    - {tag: ByPassing, agents: [veh_26, veh_25], t_start: 1.6, t_end: 4.9}
- id: fw065
  scene: embedded#0
  text: Have <A18>, <A21> and <A24> lose speed from about five seconds on.
  features: [multi-agent, relative-time, synonym]
  prompt:
    scenario_id: sumo-s2024-j000000-intersection-w0
    agents:
    - agent: veh_24
      actions:
      - {tag: Decelerate, t_start: 5.0, t_end: 8.0}
    - agent: veh_25
      actions:
      - {tag: Decelerate, t_start: 5.0, t_end: 8.0}
    - agent: veh_26
      actions:
      - {tag: Decelerate, t_start: 5.0, t_end: 8.0}
    interactions: []
- id: fw066
  scene: embedded#0
  text: The pedestrians <A8>, <A14> and <A20> keep walking at the same speed.
  features: [multi-agent, no-time]
  prompt:
    scenario_id: sumo-s2024-j000000-intersection-w0
    agents:
    - agent: p:ped_3
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
    - agent: p:ped_1
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
    - agent: p:ped_0
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
    interactions: []
- id: fw067
  scene: embedded#0
  text: <A10> drives straight in its lane at constant speed for roughly seven seconds.
  features: [relative-time]
  prompt:
    scenario_id: sumo-s2024-j000000-intersection-w0
    agents:
    - agent: veh_20
      actions:
      - {tag: KeepLane, t_start: 0.0, t_end: 7.0}
      - {tag: KeepSpeed, t_start: 0.0, t_end: 7.0}
      - {tag: Straight, t_start: 0.0, t_end: 7.0}
    interactions: []
- id: fw068
  scene: embedded#0
  text: Keep the two cyclists <A_5> and <A_6> parked for seven seconds.
  features: [multi-agent, underscore-ref]
  prompt:
    scenario_id: sumo-s2024-j000000-intersection-w0
    agents:
    - agent: bike_4
      actions:
      - {tag: Parked, t_start: 0.0, t_end: 7.0}
    - agent: bike_3
      actions:
      - {tag: Parked, t_start: 0.0, t_end: 7.0}
    interactions: []
- id: fw069
  scene: embedded#0
  text: <A22> holds its speed and lane for the full eight seconds.
  features: []
  prompt:
    scenario_id: sumo-s2024-j000000-intersection-w0
    agents:
    - agent: veh_27
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
      - {tag: KeepLane, t_start: 0.0, t_end: 8.0}
    interactions: []
- id: fw070
  scene: embedded#2
  text: <ego> moves over to the left lane after about three seconds.
  features: [ego, relative-time, synonym]
  prompt:
    scenario_id: sumo-s2024-j000002-merge-w0
    agents:
    - agent: flow1.7
      actions:
      - {tag: LeftLaneChange, t_start: 3.0, t_end: 8.0}
    interactions: []
- id: fw071
  scene: embedded#2
  text: The ego vehicle <ego> holds its lane for a little more than three seconds, then shifts one lane to the left.
  features: [ego, relative-time, synonym]
  prompt:
    scenario_id: sumo-s2024-j000002-merge-w0
    agents:
    - agent: flow1.7
      actions:
      - {tag: KeepLane, t_start: 0.0, t_end: 3.2}
      - {tag: LeftLaneChange, t_start: 3.3, t_end: 8.0}
    interactions: []
- id: fw072
  scene: embedded#2
  text: While changing lanes to the left, <ego> eases off the throttle between 3 and 6 seconds.
  features: [ego, synonym, word-order]
  prompt:
    scenario_id: sumo-s2024-j000002-merge-w0
    agents:
    - agent: flow1.7
      actions:
      - {tag: LeftLaneChange, t_start: 3.0, t_end: 6.0}
      - {tag: Decelerate, t_start: 3.0, t_end: 6.0}
    interactions: []
- id: fw073
  scene: embedded#2
  text: <A1> passes <ego> in the first three and a half seconds.
  features: [ego, interaction, multi-agent, relative-time]
  prompt:
    scenario_id: sumo-s2024-j000002-merge-w0
    agents: []
    interactions:
    - {tag: ByPassing, agents: [flow0.30, flow1.7], t_start: 0.0, t_end: 3.5}
- id: fw074
  scene: embedded#2
  text: <ego> ends up following <A1> from 4.3 to 5.7 s.
  features: [ego, interaction, multi-agent]
  prompt:
    scenario_id: sumo-s2024-j000002-merge-w0
    agents: []
    interactions:
    - {tag: Following, agents: [flow1.7, flow0.30], t_start: 4.3, t_end: 5.7}
- id: fw075
  scene: embedded#2
  text: <A6> speeds up for the first 3.6 seconds and overtakes <A3> from 4.7 to 7.4 seconds.
  features: [interaction, multi-agent]
  prompt:
    scenario_id: sumo-s2024-j000002-merge-w0
    agents:
    - agent: flow2.20
      actions:
      - {tag: Accelerate, t_start: 0.0, t_end: 3.6}
    interactions:
    - {tag: ByPassing, agents: [flow2.20, flow2.19], t_start: 4.7, t_end: 7.4}
- id: fw076
  scene: embedded#2
  text: <A7> drops its speed from 1.2 s until 6.7 s and overtakes <A5> in the meantime, between 1.3 and 4.5 s.
  features: [interaction, multi-agent, synonym]
  prompt:
    scenario_id: sumo-s2024-j000002-merge-w0
    agents:
    - agent: flow0.32
      actions:
      - {tag: Decelerate, t_start: 1.2, t_end: 6.7}
    interactions:
    - {tag: ByPassing, agents: [flow0.32, flow1.8], t_start: 1.3, t_end: 4.5}
- id: fw077
  scene: embedded#2
  text: <A5> gets faster during the first two seconds and then slows down until 6.5 seconds.
  features: [relative-time, synonym]
  prompt:
    scenario_id: sumo-s2024-j000002-merge-w0
    agents:
    - agent: flow1.8
      actions:
      - {tag: Accelerate, t_start: 0.0, t_end: 2.0}
      - {tag: Decelerate, t_start: 2.0, t_end: 6.5}
    interactions: []
- id: fw078
  scene: embedded#2
  text: <A3> and <A13> stay in their lanes at a steady speed the whole time.
  features: [multi-agent, synonym]
  prompt:
    scenario_id: sumo-s2024-j000002-merge-w0
    agents:
    - agent: flow2.19
      actions:
      - {tag: KeepLane, t_start: 0.0, t_end: 8.0}
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
    - agent: flow0.35
      actions:
      - {tag: KeepLane, t_start: 0.0, t_end: 8.0}
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
    interactions: []
- id: fw079
  scene: embedded#2
  text: <A9> accelerates for about two and a half seconds and cruises after that.
  features: [relative-time]
  prompt:
    scenario_id: sumo-s2024-j000002-merge-w0
    agents:
    - agent: flow2.21
      actions:
      - {tag: Accelerate, t_start: 0.0, t_end: 2.5}
      - {tag: KeepSpeed, t_start: 2.5, t_end: 8.0}
    interactions: []
- id: fw080
  scene: embedded#2
  text: <A10> keeps its speed for five seconds, accelerates for about a second, then slows down until the end.
  features: [relative-time]
  prompt:
    scenario_id: sumo-s2024-j000002-merge-w0
    agents:
    - agent: flow1.9
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 5.0}
      - {tag: Accelerate, t_start: 5.0, t_end: 6.0}
      - {tag: Decelerate, t_start: 6.0, t_end: 8.0}
    interactions: []
- id: fw081
  scene: embedded#2
  text: For most of the scene, from 1.2 to 6.7 seconds, <A7> keeps slowing down.
  features: [word-order]
  prompt:
    scenario_id: sumo-s2024-j000002-merge-w0
    agents:
    - agent: flow0.32
      actions:
      - {tag: Decelerate, t_start: 1.2, t_end: 6.7}
    interactions: []
- id: fw082
  scene: embedded#5
  text: Have <ego> take a left between roughly 0.7 and 3.8 seconds while it accelerates.
  features: [ego, word-order]
  prompt:
    scenario_id: sumo-s2024-j000005-random-w0
    agents:
    - agent: veh_37
      actions:
      - {tag: LeftTurn, t_start: 0.7, t_end: 3.8}
      - {tag: Accelerate, t_start: 0.7, t_end: 3.8}
    interactions: []
- id: fw083
  scene: embedded#5
  text: <ego> keeps accelerating for five seconds and holds that speed after.
  features: [ego, relative-time]
  prompt:
    scenario_id: sumo-s2024-j000005-random-w0
    agents:
    - agent: veh_37
      actions:
      - {tag: Accelerate, t_start: 0.0, t_end: 5.0}
      - {tag: KeepSpeed, t_start: 5.0, t_end: 8.0}
    interactions: []
- id: fw084
  scene: embedded#5
  text: After finishing its left turn at around 4 s, <ego> drives straight on.
  features: [ego, relative-time, word-order]
  prompt:
    scenario_id: sumo-s2024-j000005-random-w0
    agents:
    - agent: veh_37
      actions:
      - {tag: Straight, t_start: 4.0, t_end: 8.0}
    interactions: []
- id: fw085
  scene: embedded#5
  text: <A24> shifts into the right lane between 0.3 and 4.7 seconds and then stays in it.
  features: [synonym]
  prompt:
    scenario_id: sumo-s2024-j000005-random-w0
    agents:
    - agent: veh_16
      actions:
      - {tag: RightLaneChange, t_start: 0.3, t_end: 4.7}
      - {tag: KeepLane, t_start: 4.8, t_end: 8.0}
    interactions: []
- id: fw086
  scene: embedded#5
  text: <A25> turns left from 1.2 s to 4.3 s and afterwards changes over to the right lane.
  features: [synonym]
  prompt:
    scenario_id: sumo-s2024-j000005-random-w0
    agents:
    - agent: veh_126
      actions:
      - {tag: LeftTurn, t_start: 1.2, t_end: 4.3}
      - {tag: RightLaneChange, t_start: 4.4, t_end: 8.0}
    interactions: []
- id: fw087
  scene: embedded#5
  text: <A2> veers right in the first couple of seconds while gaining speed.
  features: [relative-time, synonym]
  prompt:
    scenario_id: sumo-s2024-j000005-random-w0
    agents:
    - agent: veh_160
      actions:
      - {tag: RightTurn, t_start: 0.0, t_end: 2.0}
      - {tag: Accelerate, t_start: 0.0, t_end: 2.0}
    interactions: []
- id: fw088
  scene: embedded#5
  text: <A12> follows <A9>, which itself follows the bicycle <A8>, for the whole scene.
  features: [interaction, multi-agent, word-order]
  prompt:
    scenario_id: sumo-s2024-j000005-random-w0
    agents: []
    interactions:
    - {tag: Following, agents: [veh_45, veh_143], t_start: 0.0, t_end: 8.0}
    - {tag: Following, agents: [veh_143, bike_22], t_start: 0.0, t_end: 8.0}
- id: fw089
  scene: embedded#5
  text: <A18> sticks behind <A12> and <A20> sticks behind <A18>, all eight seconds.
  features: [interaction, multi-agent, synonym]
  prompt:
    scenario_id: sumo-s2024-j000005-random-w0
    agents: []
    interactions:
    - {tag: Following, agents: [veh_186, veh_45], t_start: 0.0, t_end: 8.0}
    - {tag: Following, agents: [veh_209, veh_186], t_start: 0.0, t_end: 8.0}
- id: fw090
  scene: embedded#5
  text: From about 5.5 s on, <A9>, <A12>, <A17> and <A18> all slow down.
  features: [multi-agent, relative-time, word-order]
  prompt:
    scenario_id: sumo-s2024-j000005-random-w0
    agents:
    - agent: veh_143
      actions:
      - {tag: Decelerate, t_start: 5.5, t_end: 8.0}
    - agent: veh_45
      actions:
      - {tag: Decelerate, t_start: 5.5, t_end: 8.0}
    - agent: veh_71
      actions:
      - {tag: Decelerate, t_start: 5.5, t_end: 8.0}
    - agent: veh_186
      actions:
      - {tag: Decelerate, t_start: 5.5, t_end: 8.0}
    interactions: []
- id: fw091
  scene: embedded#5
  text: <A3> holds a constant speed for about two seconds, then accelerates up to 7.6 s.
  features: [relative-time]
  prompt:
    scenario_id: sumo-s2024-j000005-random-w0
    agents:
    - agent: veh_33
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 2.0}
      - {tag: Accelerate, t_start: 2.0, t_end: 7.6}
    interactions: []
- id: fw092
  scene: embedded#5
  text: Pedestrians <A5>, <A6> and <A13> walk straight on at their current speed.
  features: [multi-agent, no-time]
  prompt:
    scenario_id: sumo-s2024-j000005-random-w0
    agents:
    - agent: p:ped_97
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
      - {tag: Straight, t_start: 0.0, t_end: 8.0}
    - agent: p:ped_7
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
      - {tag: Straight, t_start: 0.0, t_end: 8.0}
    - agent: p:ped_84
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
      - {tag: Straight, t_start: 0.0, t_end: 8.0}
    interactions: []
- id: fw093
  scene: embedded#5
  text: <A10> slows between 1.5 and 5.6 s and then speeds up again till the end.
  features: [synonym]
  prompt:
    scenario_id: sumo-s2024-j000005-random-w0
    agents:
    - agent: veh_203
      actions:
      - {tag: Decelerate, t_start: 1.5, t_end: 5.6}
      - {tag: Accelerate, t_start: 5.7, t_end: 8.0}
    interactions: []
- id: fw094
  scene: embedded#5
  text: <A23> follows <A20> after roughly two seconds.
  features: [interaction, multi-agent, relative-time]
  prompt:
    scenario_id: sumo-s2024-j000005-random-w0
    agents: []
    interactions:
    - {tag: Following, agents: [veh_123, veh_209], t_start: 2.0, t_end: 8.0}
- id: fw095
  scene: embedded#13
  text: <ego> keeps following <A6> from start to end, in its lane.
  features: [ego, interaction, multi-agent]
  prompt:
    scenario_id: sumo-s2024-j000013-tjunction-w0
    agents:
    - agent: veh_23
      actions:
      - {tag: KeepLane, t_start: 0.0, t_end: 8.0}
    interactions:
    - {tag: Following, agents: [veh_23, veh_16], t_start: 0.0, t_end: 8.0}
- id: fw096
  scene: embedded#13
  text: <A5> drives behind <ego> for all eight seconds.
  features: [ego, interaction, multi-agent, synonym]
  prompt:
    scenario_id: sumo-s2024-j000013-tjunction-w0
    agents: []
    interactions:
    - {tag: Following, agents: [veh_31, veh_23], t_start: 0.0, t_end: 8.0}
- id: fw097
  scene: embedded#13
  text: Cyclists <A2> and <A3> stop from 2.7 to 5.6 s and then pedal off faster.
  features: [multi-agent, synonym]
  prompt:
    scenario_id: sumo-s2024-j000013-tjunction-w0
    agents:
    - agent: bike_3
      actions:
      - {tag: Stopping, t_start: 2.7, t_end: 5.6}
      - {tag: Accelerate, t_start: 5.7, t_end: 8.0}
    - agent: bike_2
      actions:
      - {tag: Stopping, t_start: 2.7, t_end: 5.6}
      - {tag: Accelerate, t_start: 5.7, t_end: 8.0}
    interactions: []
- id: fw098
  scene: embedded#13
  text: <A2> lets <A12> go first between 1.5 and 2.9 seconds, then waits for <A17> until 4.5 s.
  features: [interaction, multi-agent, synonym]
  prompt:
    scenario_id: sumo-s2024-j000013-tjunction-w0
    agents: []
    interactions:
    - {tag: Yielding, agents: [bike_3, veh_21], t_start: 1.5, t_end: 2.9}
    - {tag: Yielding, agents: [bike_3, veh_28], t_start: 3.0, t_end: 4.5}
- id: fw099
  scene: embedded#13
  text: <A19> yields to <A12> from 2.6 to 3.9 s, to <A17> from 4.2 to 5.5 s, and to <A20> from 6 to 7.3 s.
  features: [interaction, multi-agent]
  prompt:
    scenario_id: sumo-s2024-j000013-tjunction-w0
    agents: []
    interactions:
    - {tag: Yielding, agents: [veh_35, veh_21], t_start: 2.6, t_end: 3.9}
    - {tag: Yielding, agents: [veh_35, veh_28], t_start: 4.2, t_end: 5.5}
    - {tag: Yielding, agents: [veh_35, veh_29], t_start: 6.0, t_end: 7.3}
- id: fw100
  scene: embedded#13
  text: <A14> picks up speed in the first second, brakes between 1.6 and 4.4 seconds and is stopped for the last three seconds.
  features: [relative-time]
  prompt:
    scenario_id: sumo-s2024-j000013-tjunction-w0
    agents:
    - agent: veh_25
      actions:
      - {tag: Accelerate, t_start: 0.0, t_end: 1.0}
      - {tag: Decelerate, t_start: 1.6, t_end: 4.4}
      - {tag: Stopping, t_start: 5.0, t_end: 8.0}
    interactions: []
- id: fw101
  scene: embedded#13
  text: Between 1.2 and 4.1 seconds, <A15> goes around <A14>.
  features: [interaction, multi-agent, synonym, word-order]
  prompt:
    scenario_id: sumo-s2024-j000013-tjunction-w0
    agents: []
    interactions:
    - {tag: ByPassing, agents: [veh_36, veh_25], t_start: 1.2, t_end: 4.1}
- id: fw102
  scene: embedded#13
  text: <A1> accelerates the entire time and runs alongside <A5> on its left from 3.2 to 7.1 s.
  features: [interaction, multi-agent, synonym]
  prompt:
    scenario_id: sumo-s2024-j000013-tjunction-w0
    agents:
    - agent: veh_17
      actions:
      - {tag: Accelerate, t_start: 0.0, t_end: 8.0}
    interactions:
    - {tag: ParallelDriving, agents: [veh_17, veh_31], t_start: 3.2, t_end: 7.1}
- id: fw103
  scene: embedded#13
  text: <A13> makes a right between about one and four seconds, following <A9> later from 3.7 s.
  features: [interaction, multi-agent, relative-time]
  prompt:
    scenario_id: sumo-s2024-j000013-tjunction-w0
    agents:
    - agent: veh_27
      actions:
      - {tag: RightTurn, t_start: 1.0, t_end: 4.0}
    interactions:
    - {tag: Following, agents: [veh_27, veh_19], t_start: 3.7, t_end: 8.0}
- id: fw104
  scene: embedded#13
  text: <A9> turns right during the first two seconds and then goes straight.
  features: [relative-time]
  prompt:
    scenario_id: sumo-s2024-j000013-tjunction-w0
    agents:
    - agent: veh_19
      actions:
      - {tag: RightTurn, t_start: 0.0, t_end: 2.0}
      - {tag: Straight, t_start: 2.0, t_end: 8.0}
    interactions: []
- id: fw105
  scene: embedded#13
  text: '<A8>, <A18> and <A19> all end up stopped: <A8> from 2.7 s, <A18> from 6.4 s and <A19> from 3 s.'
  features: [multi-agent]
  prompt:
    scenario_id: sumo-s2024-j000013-tjunction-w0
    agents:
    - agent: veh_22
      actions:
      - {tag: Stopping, t_start: 2.7, t_end: 8.0}
    - agent: veh_26
      actions:
      - {tag: Stopping, t_start: 6.4, t_end: 8.0}
    - agent: veh_35
      actions:
      - {tag: Stopping, t_start: 3.0, t_end: 8.0}
    interactions: []
- id: fw106
  scene: embedded#13
  text: <A29>, <A30>, <A31> and <A32> brake towards the end, from about seven seconds.
  features: [multi-agent, relative-time, synonym]
  prompt:
    scenario_id: sumo-s2024-j000013-tjunction-w0
    agents:
    - agent: veh_42
      actions:
      - {tag: Decelerate, t_start: 7.0, t_end: 8.0}
    - agent: veh_39
      actions:
      - {tag: Decelerate, t_start: 7.0, t_end: 8.0}
    - agent: veh_41
      actions:
      - {tag: Decelerate, t_start: 7.0, t_end: 8.0}
    - agent: veh_40
      actions:
      - {tag: Decelerate, t_start: 7.0, t_end: 8.0}
    interactions: []
- id: fw107
  scene: embedded#13
  text: <A17> drives next to <A16> on the left for the first 3.7 seconds and passes it from 2.6 to 3.9 seconds.
  features: [interaction, multi-agent, synonym]
  prompt:
    scenario_id: sumo-s2024-j000013-tjunction-w0
    agents: []
    interactions:
    - {tag: ParallelDriving, agents: [veh_28, veh_34], t_start: 0.0, t_end: 3.7}
    - {tag: ByPassing, agents: [veh_28, veh_34], t_start: 2.6, t_end: 3.9}
- id: fw108
  scene: embedded#13
  text: Make <A24> slow down over roughly five seconds, starting at 0.7 s, and stop at the very end.
  features: [relative-time]
  prompt:
    scenario_id: sumo-s2024-j000013-tjunction-w0
    agents:
    - agent: veh_37
      actions:
      - {tag: Decelerate, t_start: 0.7, t_end: 5.7}
      - {tag: Stopping, t_start: 7.0, t_end: 8.0}
    interactions: []
- id: fw109
  scene: embedded#13
  text: The walkers <A23> and <A26> go straight at a constant pace.
  features: [multi-agent, no-time, synonym]
  prompt:
    scenario_id: sumo-s2024-j000013-tjunction-w0
    agents:
    - agent: p:ped_2
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
      - {tag: Straight, t_start: 0.0, t_end: 8.0}
    - agent: p:ped_0
      actions:
      - {tag: KeepSpeed, t_start: 0.0, t_end: 8.0}
      - {tag: Straight, t_start: 0.0, t_end: 8.0}
    interactions: []
- id: fw110
  scene: embedded#13
  text: 'Nobody overtakes anyone here: <A20> simply follows <A17> for the first 5.7 seconds.'
  features: [interaction, multi-agent, word-order]
  prompt:
    scenario_id: sumo-s2024-j000013-tjunction-w0
    agents: []
    interactions:
    - {tag: Following, agents: [veh_29, veh_28], t_start: 0.0, t_end: 5.7}
