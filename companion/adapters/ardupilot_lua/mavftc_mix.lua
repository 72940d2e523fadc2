-- mavftc_mix.lua: the mavftc companion's motor-mix compensation for ArduCopter's dynamic
-- scripting matrix (FRAME_CLASS 17). Shipped with mavftc (companion/adapters/ardupilot_lua);
-- install: copy to the vehicle's scripts/ folder with ArduPilot's MAVLink/ modules (see
-- docs/real_autopilots.md). Needs ArduPilot 4.5.0 or later: the mavlink: methods,
-- mavlink:block_command and the MAVLink/mavlink_msgs module with COMMAND_LONG and COMMAND_ACK
-- first shipped in Copter-4.5.0.
--
-- What it does:
--   * sets up the matrix for a quad, plus (FRAME_TYPE 0) or X (FRAME_TYPE 1), motors numbered
--     as ArduPilot numbers its outputs, and loads ArduPilot's nominal factor table;
--   * takes the companion's compensation as COMMAND_LONG MAV_CMD_USER_1 (31010), left to this
--     script by mavlink:block_command:
--       param1..4  effectiveness of motors 1..4, each in [MFTC_EMIN, 1]
--       param5     sequence number, a whole number strictly above the last accepted one
--       param6     table: 0 nominal (reset), 1 compensated, 2 yaw-sacrificing
--       param7     motor count, must be 4
--     from MFTC_SYSID / MFTC_COMPID only, only while armed; answers COMMAND_ACK ACCEPTED, or
--     DENIED with the reason in a STATUSTEXT; a denied command changes nothing;
--   * goes back to the nominal table on disarm (and the sequence starts again);
--   * announces itself at 1 Hz: NAMED_VALUE_FLOAT "MFTC_VER" = its version on every active
--     channel (gcs:send_named_float; negative: present but inactive, e.g. an unknown frame or a
--     MAVLink set-up another script already took);
--   * runs every in-flight step in pcall: on an error it loads the nominal table, never leaves
--     a half-built one (a table is built completely before load_factors is called).
-- The tables equal companion/model/ardupilot_mix.py's (tests/unit/test_ardupilot_lua.py).

local VERSION = 1
local PARAM_TABLE_KEY = 77
local PARAM_PREFIX = "MFTC_"
local MAV_CMD_USER_1 = 31010
local MAV_RESULT_ACCEPTED = 0
local MAV_RESULT_DENIED = 2
local MAV_SEVERITY_WARNING = 4
local MAV_SEVERITY_INFO = 6
local N_MOTORS = 4
local TABLE_NOMINAL = 0
local TABLE_COMPENSATED = 1
local TABLE_YAW_SACRIFICE = 2
local FRAME_TYPE_PLUS = 0
local FRAME_TYPE_X = 1
local UPDATE_PERIOD_MS = 10
local ANNOUNCE_PERIOD_MS = 1000
-- mavlink:init's two arguments are named in opposite orders by docs.lua and the example:
-- the same value for both is right under either reading
local MAVLINK_QUEUE = 8
local ANNOUNCEMENT = "MFTC_VER"

-- script parameters: MFTC_ENABLE, MFTC_SYSID, MFTC_COMPID, MFTC_EMIN
assert(param:add_table(PARAM_TABLE_KEY, PARAM_PREFIX, 4), "mavftc_mix: could not add param table")
assert(param:add_param(PARAM_TABLE_KEY, 1, "ENABLE", 1), "mavftc_mix: could not add MFTC_ENABLE")
assert(param:add_param(PARAM_TABLE_KEY, 2, "SYSID", 1), "mavftc_mix: could not add MFTC_SYSID")
assert(param:add_param(PARAM_TABLE_KEY, 3, "COMPID", 191), "mavftc_mix: could not add MFTC_COMPID")
assert(param:add_param(PARAM_TABLE_KEY, 4, "EMIN", 0.05), "mavftc_mix: could not add MFTC_EMIN")

local mavlink_msgs = require("MAVLink/mavlink_msgs")
local COMMAND_LONG_ID = mavlink_msgs.get_msgid("COMMAND_LONG")
local msg_map = {}
msg_map[COMMAND_LONG_ID] = "COMMAND_LONG"

-- ArduPilot's own tables (AP_MotorsMatrix::setup_quad_matrix, normalised): motor i (1-based) →
-- {roll, pitch, yaw, throttle}, and the testing order of each output
local NOMINAL = {
  [FRAME_TYPE_PLUS] = {
    factors = {{-0.5, 0.0, 0.5, 1.0}, {0.5, 0.0, 0.5, 1.0}, {0.0, 0.5, -0.5, 1.0}, {0.0, -0.5, -0.5, 1.0}},
    testing_order = {2, 4, 1, 3},
  },
  [FRAME_TYPE_X] = {
    factors = {{-0.5, 0.5, 0.5, 1.0}, {0.5, -0.5, 0.5, 1.0}, {0.5, 0.5, -0.5, 1.0}, {-0.5, -0.5, -0.5, 1.0}},
    testing_order = {1, 3, 4, 2},
  },
}

local nominal = nil        -- rows of the frame's nominal table
local active = false       -- matrix set up and nominal table loaded
local last_seq = -1        -- last accepted sequence number (reset on disarm)
local was_armed = false
local table_kind = TABLE_NOMINAL
local last_announce_ms = -ANNOUNCE_PERIOD_MS

-- a motor_factor_table built completely from rows; nothing is loaded here
local function build(rows)
  local t = motor_factor_table()
  for i = 1, N_MOTORS do
    local r = rows[i]
    t:roll(i - 1, r[1])
    t:pitch(i - 1, r[2])
    t:yaw(i - 1, r[3])
    t:throttle(i - 1, r[4])
  end
  return t
end

local function load_nominal()
  Motors_dynamic:load_factors(build(nominal))
  table_kind = TABLE_NOMINAL
end

-- compensated: pinv(M diag(e)) of a square quad = motor i's nominal row divided by e_i
local function compensated_rows(e)
  local rows = {}
  for i = 1, N_MOTORS do
    local n = nominal[i]
    rows[i] = {n[1] / e[i], n[2] / e[i], n[3] / e[i], n[4] / e[i]}
  end
  return rows
end

-- 3x3 inverse by cofactors
local function inverse3(a)
  local det = a[1][1] * (a[2][2] * a[3][3] - a[2][3] * a[3][2])
            - a[1][2] * (a[2][1] * a[3][3] - a[2][3] * a[3][1])
            + a[1][3] * (a[2][1] * a[3][2] - a[2][2] * a[3][1])
  assert(det ~= 0.0, "singular thrust/roll/pitch rows")
  local c = {
    {a[2][2] * a[3][3] - a[2][3] * a[3][2], a[1][3] * a[3][2] - a[1][2] * a[3][3], a[1][2] * a[2][3] - a[1][3] * a[2][2]},
    {a[2][3] * a[3][1] - a[2][1] * a[3][3], a[1][1] * a[3][3] - a[1][3] * a[3][1], a[1][3] * a[2][1] - a[1][1] * a[2][3]},
    {a[2][1] * a[3][2] - a[2][2] * a[3][1], a[1][2] * a[3][1] - a[1][1] * a[3][2], a[1][1] * a[2][2] - a[1][2] * a[2][1]},
  }
  for r = 1, 3 do
    for k = 1, 3 do c[r][k] = c[r][k] / det end
  end
  return c
end

-- yaw-sacrificing: pinv of the throttle/roll/pitch rows of F·diag(e) (F: the nominal factor
-- columns, proportional to the geometry's rows for a symmetric quad), each column scaled back by
-- |f_k|² so that e = 1 gives the nominal columns; yaw factors zero
local function yaw_sacrifice_rows(e)
  local axes = {4, 1, 2}  -- throttle, roll, pitch columns of a nominal row
  local f = {}
  for k = 1, 3 do
    f[k] = {}
    for i = 1, N_MOTORS do f[k][i] = nominal[i][axes[k]] end
  end
  local g = {}
  for r = 1, 3 do
    g[r] = {}
    for k = 1, 3 do
      local s = 0.0
      for i = 1, N_MOTORS do s = s + f[r][i] * e[i] * e[i] * f[k][i] end
      g[r][k] = s
    end
  end
  local gi = inverse3(g)
  local norm2 = {}
  for k = 1, 3 do
    local s = 0.0
    for i = 1, N_MOTORS do s = s + f[k][i] * f[k][i] end
    norm2[k] = s
  end
  local rows = {}
  for i = 1, N_MOTORS do
    local col = {}
    for k = 1, 3 do
      local s = 0.0
      for r = 1, 3 do s = s + e[i] * f[r][i] * gi[r][k] end
      col[k] = s * norm2[k]
    end
    rows[i] = {col[2], col[3], 0.0, col[1]}
  end
  return rows
end

local function is_finite(x)
  return type(x) == "number" and x == x and x ~= math.huge and x ~= -math.huge
end

-- the reason a command is refused, or nil; e: the effectiveness it carries
local function check(cmd, e)
  if cmd.sysid ~= param:get(PARAM_PREFIX .. "SYSID") or cmd.compid ~= param:get(PARAM_PREFIX .. "COMPID") then
    return "sender " .. tostring(cmd.sysid) .. "/" .. tostring(cmd.compid)
  end
  if param:get(PARAM_PREFIX .. "ENABLE") ~= 1 then return "MFTC_ENABLE 0" end
  if not arming:is_armed() then return "disarmed" end
  local p = {cmd.param1, cmd.param2, cmd.param3, cmd.param4, cmd.param5, cmd.param6, cmd.param7}
  for k = 1, 7 do
    if not is_finite(p[k]) then return "param" .. k .. " not finite" end
  end
  if cmd.param7 ~= N_MOTORS then return "motor count " .. tostring(cmd.param7) end
  local seq = cmd.param5
  if seq ~= math.floor(seq) or seq <= last_seq then return "sequence " .. tostring(seq) end
  local kind = cmd.param6
  if kind ~= TABLE_NOMINAL and kind ~= TABLE_COMPENSATED and kind ~= TABLE_YAW_SACRIFICE then
    return "table " .. tostring(kind)
  end
  local e_min = param:get(PARAM_PREFIX .. "EMIN")
  for i = 1, N_MOTORS do
    if e[i] < e_min or e[i] > 1.0 then return "effectiveness " .. i .. " out of range" end
  end
  return nil
end

-- one command: the result to acknowledge and the reason of a refusal
local function handle(cmd)
  local e = {cmd.param1, cmd.param2, cmd.param3, cmd.param4}
  local reason = check(cmd, e)
  if reason ~= nil then return MAV_RESULT_DENIED, reason end
  local kind = math.floor(cmd.param6)
  local rows = nominal
  if kind == TABLE_COMPENSATED then
    rows = compensated_rows(e)
  elseif kind == TABLE_YAW_SACRIFICE then
    rows = yaw_sacrifice_rows(e)
  end
  -- built completely (an error here leaves the table loaded before), then loaded in one call
  local t = build(rows)
  Motors_dynamic:load_factors(t)
  table_kind = kind
  last_seq = cmd.param5
  return MAV_RESULT_ACCEPTED, nil
end

local function send_ack(chan, cmd, result)
  local ack = {command = cmd.command, result = result, progress = 0, result_param2 = 0,
               target_system = cmd.sysid, target_component = cmd.compid}
  mavlink:send_chan(chan, mavlink_msgs.encode("COMMAND_ACK", ack))
end

-- ArduPilot sends it on every active channel (the companion may be on any of them) and needs no
-- MAVLink/ message module for it
local function announce(now_ms, value)
  if now_ms - last_announce_ms < ANNOUNCE_PERIOD_MS then return end
  last_announce_ms = now_ms
  gcs:send_named_float(ANNOUNCEMENT, value)
end

local function setup()
  mavlink:init(MAVLINK_QUEUE, MAVLINK_QUEUE)
  local frame = param:get("FRAME_TYPE")
  local entry = NOMINAL[frame]
  if entry == nil then
    gcs:send_text(MAV_SEVERITY_WARNING, "mavftc_mix: FRAME_TYPE " .. tostring(frame) .. " not supported")
    return false
  end
  nominal = entry.factors
  for i = 1, N_MOTORS do
    Motors_dynamic:add_motor(i - 1, entry.testing_order[i])
  end
  Motors_dynamic:load_factors(build(nominal))
  if not Motors_dynamic:init(N_MOTORS) then
    gcs:send_text(MAV_SEVERITY_WARNING, "mavftc_mix: Motors_dynamic:init failed")
    return false
  end
  motors:set_frame_string("mavftc dynamic " .. (frame == FRAME_TYPE_PLUS and "plus" or "x"))
  -- one receive queue for every script: a COMMAND_LONG another script registered would be
  -- taken by whichever script reads the queue first, so this script then stays inactive
  if not mavlink:register_rx_msgid(COMMAND_LONG_ID) then
    gcs:send_text(MAV_SEVERITY_WARNING, "mavftc_mix: COMMAND_LONG already taken by another script")
    return false
  end
  if not mavlink:block_command(MAV_CMD_USER_1) then
    gcs:send_text(MAV_SEVERITY_WARNING, "mavftc_mix: MAV_CMD_USER_1 could not be blocked")
    return false
  end
  gcs:send_text(MAV_SEVERITY_INFO, "mavftc_mix " .. VERSION .. ": nominal table loaded")
  return true
end

local function step()
  local armed = arming:is_armed()
  if was_armed and not armed then
    if table_kind ~= TABLE_NOMINAL then load_nominal() end
    last_seq = -1
  end
  was_armed = armed
  local raw, chan = mavlink:receive_chan()
  while raw ~= nil do
    local cmd = mavlink_msgs.decode(raw, msg_map)
    if cmd ~= nil and cmd.msgid == COMMAND_LONG_ID and cmd.command == MAV_CMD_USER_1 then
      local ok, result, reason = pcall(handle, cmd)
      if not ok then
        reason = "error: " .. tostring(result)
        result = MAV_RESULT_DENIED
        load_nominal()
      end
      if reason ~= nil then
        gcs:send_text(MAV_SEVERITY_WARNING, "mavftc_mix: denied: " .. reason)
      end
      send_ack(chan, cmd, result)
    end
    raw, chan = mavlink:receive_chan()
  end
end

local function update()
  local now_ms = millis():toint()
  if not active then
    announce(now_ms, -VERSION)
    return update, ANNOUNCE_PERIOD_MS
  end
  local ok, err = pcall(step)
  if not ok then
    gcs:send_text(MAV_SEVERITY_WARNING, "mavftc_mix: error, nominal table: " .. tostring(err))
    pcall(load_nominal)
  end
  announce(now_ms, VERSION)
  return update, UPDATE_PERIOD_MS
end

-- a set-up error (e.g. mavlink:init refused, "no registrations free") leaves the script inactive
-- and announcing so, never half set up
local setup_ok, setup_result = pcall(setup)
if not setup_ok then
  gcs:send_text(MAV_SEVERITY_WARNING, "mavftc_mix: set-up failed: " .. tostring(setup_result))
end
active = setup_ok and setup_result
return update()
