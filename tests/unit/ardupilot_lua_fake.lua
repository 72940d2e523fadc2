-- A fake of the ArduPilot scripting bindings mavftc_mix.lua uses, written from
-- libraries/AP_Scripting/docs/docs.lua (signatures and return types as documented there), plus a
-- stand-in for the MAVLink/mavlink_msgs module that passes decoded tables through unchanged.
-- The test drives it through the global `fake`.
fake = {params = {}, loaded = {}, texts = {}, sent = {}, rx = {}, armed = false, now_ms = 0,
        motors = {}, init_n = nil, blocked = {}, registered = {}, fail_load = false, named = {},
        rx_taken = false}

param = {}
function param:add_table(table_key, prefix, num_params) fake.prefix = prefix; return true end
function param:add_param(table_key, param_num, name, default_value)
  local full = fake.prefix .. name
  if fake.params[full] == nil then fake.params[full] = default_value end
  return true
end
function param:get(name) return fake.params[name] end

-- motor_factor_table_ud: array fields get/set by 0-based index
local factor_mt = {}
factor_mt.__index = factor_mt
local function field(name)
  factor_mt[name] = function(self, index, value)
    if value == nil then return self[name .. "_"][index] end
    self[name .. "_"][index] = value
  end
end
field("roll"); field("pitch"); field("yaw"); field("throttle")
function motor_factor_table()
  return setmetatable({roll_ = {}, pitch_ = {}, yaw_ = {}, throttle_ = {}}, factor_mt)
end

Motors_dynamic = {}
function Motors_dynamic:add_motor(motor_num, testing_order) fake.motors[motor_num] = testing_order end
function Motors_dynamic:init(expected_num_motors)
  local n = 0
  for _ in pairs(fake.motors) do n = n + 1 end
  fake.init_n = expected_num_motors
  return #fake.loaded > 0 and n == expected_num_motors
end
function Motors_dynamic:load_factors(t)
  if fake.fail_load then error("load_factors failed") end
  local copy = {}
  for i = 0, 3 do copy[i + 1] = {t:roll(i), t:pitch(i), t:yaw(i), t:throttle(i)} end
  fake.loaded[#fake.loaded + 1] = copy
end

motors = {}
function motors:set_frame_string(s) fake.frame_string = s end
arming = {}
function arming:is_armed() return fake.armed end
gcs = {}
function gcs:send_text(severity, text) fake.texts[#fake.texts + 1] = {severity, text} end
function gcs:send_named_float(name, value) fake.named[#fake.named + 1] = {name = name, value = value} end

local uint32_mt = {__index = {toint = function(self) return self.v end, tofloat = function(self) return self.v + 0.0 end}}
function millis() return setmetatable({v = fake.now_ms}, uint32_mt) end

mavlink = {}
function mavlink:init(a, b) fake.mavlink_init = {a, b} end
-- false: the id was registered already (by another script: the queue is shared)
function mavlink:register_rx_msgid(msg_id)
  if fake.rx_taken then return false end
  fake.registered[#fake.registered + 1] = msg_id
  return true
end
function mavlink:block_command(command_id) fake.blocked[#fake.blocked + 1] = command_id; return true end
function mavlink:receive_chan()
  local m = table.remove(fake.rx, 1)
  if m == nil then return nil end
  return m, 1, setmetatable({v = fake.now_ms}, uint32_mt)
end
function mavlink:send_chan(chan, msgid, message)
  fake.sent[#fake.sent + 1] = {chan = chan, msgid = msgid, msg = message}
end

local MSG_IDS = {COMMAND_LONG = 76, COMMAND_ACK = 77, NAMED_VALUE_INT = 252}
package.preload["MAVLink/mavlink_msgs"] = function()
  return {
    get_msgid = function(name) return MSG_IDS[name] end,
    decode = function(message, msg_map) if msg_map[message.msgid] then return message end return nil end,
    encode = function(name, message) message._name = name; return MSG_IDS[name], message end,
  }
end
