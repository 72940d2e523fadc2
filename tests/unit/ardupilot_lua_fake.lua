-- A fake of the ArduPilot scripting bindings mavftc_mix.lua uses, written from
-- libraries/AP_Scripting/docs/docs.lua (signatures and return types as documented there) and
-- lua_bindings.cpp (what mavlink:receive_chan hands over), plus a MAVLink/mavlink_msgs module of
-- the same interface and byte conventions as ArduPilot's (modules/MAVLink/mavlink_msgs.lua):
-- messages arrive as the bytes of a C mavlink_message_t and payloads leave as packed strings.
-- The test drives it through the global `fake`; it fills fake.msg_defs from the MAVLink dialect.
fake = {params = {}, loaded = {}, texts = {}, sent = {}, rx = {}, armed = false, now_ms = 0,
        motors = {}, init_n = nil, blocked = {}, registered = {}, fail_load = false, named = {}, msg_defs = {},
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

-- fake.msg_defs[name] = {id = n, crc_extra = n, fields = {{name, "<fmt"}, ...}} in wire order,
-- as in ArduPilot's generated mavlink_msg_NAME.lua
local function msg_def(name)
  local d = name ~= nil and fake.msg_defs[name] or nil
  if d == nil then error("Unknown MAVLink message " .. tostring(name)) end
  return d
end

-- MAVLink's X.25 CRC (CRC-16/MCRF4XX)
local function crc_x25(buffer)
  local crc = 0xFFFF
  for i = 1, #buffer do
    local tmp = string.byte(buffer, i) ~ (crc & 0xFF)
    tmp = (tmp ~ (tmp << 4)) & 0xFF
    crc = ((crc >> 8) ~ (tmp << 8) ~ (tmp << 3) ~ (tmp >> 4)) & 0xFFFF
  end
  return crc
end

-- mavlink_message_t: checksum (uint16), magic, len, incompat_flags, compat_flags, seq, sysid,
-- compid (uint8 each), msgid (24 bit), then the payload (zero-filled past len)
local HEADER_FORMAT = "<I2BBBBBBBI3"
local PAYLOAD_OFFSET = 13
-- the CRC covers len .. msgid and the payload as sent, then the message's crc_extra
local CRC_FROM = 4

package.preload["MAVLink/mavlink_msgs"] = function()
  local M = {}
  function M.get_msgid(name) return msg_def(name).id end
  function M.decode(message, msg_map)
    local r = {}
    r.checksum, r.magic, r.payload_length, r.incompat_flags, r.compat_flags, r.seq, r.sysid, r.compid,
      r.msgid = string.unpack(HEADER_FORMAT, message)
    local d = msg_def(msg_map[r.msgid])
    local sent = string.sub(message, CRC_FROM, PAYLOAD_OFFSET - 1 + r.payload_length)
    if crc_x25(sent .. string.char(d.crc_extra)) ~= r.checksum then return nil end
    local offset = PAYLOAD_OFFSET
    for _, f in ipairs(d.fields) do r[f[1]], offset = string.unpack(f[2], message, offset) end
    return r
  end
  function M.encode(name, message)
    local d = msg_def(name)
    local format, values = "<", {}
    for i, f in ipairs(d.fields) do
      format = format .. string.sub(f[2], 2)
      values[i] = message[f[1]]
    end
    -- a missing field is an error here as in ArduPilot's module (string.pack gets no value)
    return d.id, string.pack(format, table.unpack(values, 1, #d.fields))
  end
  return M
end
