// Every message of pihr protocol 1.0 (protocol/messages.py, protocol/schema/*.json), both directions.
// Client → server: Hello, Pose, Pick, Place, Grabbed, Placed, ResetDone, Bye.
// Server → client: Welcome, Task, Plan, Offset, ResetPrompt, ResetClear, State, SessionDone, Error.
// Server frames may gain fields in later versions: the parsers ignore fields they do not know.
using System;
using System.Collections.Generic;
using Newtonsoft.Json.Linq;

namespace Pihr
{
    /// <summary>One frame: a JSON object with a <c>type</c>.</summary>
    public abstract class Message
    {
        public abstract string Type { get; }

        /// <summary>True for the messages a client sends, false for the server's.</summary>
        public abstract bool FromClient { get; }

        /// <summary>The frame's JSON object (optional fields left out when unset).</summary>
        public virtual JObject ToJObject()
        {
            return new JObject { { "type", Type } };
        }

        public string ToJson()
        {
            return Json.Write(ToJObject());
        }

        public override string ToString()
        {
            return ToJson();
        }
    }

    // --- client → server ------------------------------------------------------------------------

    /// <summary>First message of every connection (and of every reconnection).</summary>
    public sealed class HelloMessage : Message
    {
        public string Protocol = global::Pihr.Protocol.Version;
        /// <summary>May be left null when the server runs one session.</summary>
        public string Session;
        public string User;
        public string Token;

        public override string Type { get { return "hello"; } }
        public override bool FromClient { get { return true; } }

        public override JObject ToJObject()
        {
            JObject o = base.ToJObject();
            o["protocol"] = Protocol;
            if (Session != null)
                o["session"] = Session;
            o["user"] = User;
            o["token"] = Token;
            return o;
        }

        internal static HelloMessage Parse(JObject o)
        {
            return new HelloMessage
            {
                Protocol = Json.String(o, "protocol"), Session = Json.String(o, "session", false),
                User = Json.String(o, "user"), Token = Json.String(o, "token")
            };
        }
    }

    /// <summary>The real hand (and optionally tracked props); answered by one <see cref="OffsetMessage"/>.</summary>
    public sealed class PoseMessage : Message
    {
        public long Seq;
        /// <summary>The client's clock (s, non-negative).</summary>
        public double T;
        public Vec3 Hand;
        /// <summary>Tracked props, prop id → position (null: none). The real position wins.</summary>
        public Dictionary<string, Vec3> Props;

        public override string Type { get { return "pose"; } }
        public override bool FromClient { get { return true; } }

        public override JObject ToJObject()
        {
            JObject o = base.ToJObject();
            o["seq"] = Seq;
            o["t"] = T;
            o["hand"] = Hand.ToJArray();
            if (Props != null)
            {
                var p = new JObject();
                foreach (var kv in Props)
                    p[kv.Key] = kv.Value.ToJArray();
                o["props"] = p;
            }
            return o;
        }

        internal static PoseMessage Parse(JObject o)
        {
            var m = new PoseMessage { Seq = Json.Integer(Json.Field(o, "seq", true), "seq"),
                                      T = Json.Number(Json.Field(o, "t", true), "t"), Hand = Json.Point(o, "hand") };
            JObject props = Json.Object(o, "props", false);
            if (props != null)
            {
                m.Props = new Dictionary<string, Vec3>();
                foreach (var kv in props)
                    m.Props[kv.Key] = Vec3.FromToken(kv.Value, "props." + kv.Key);
            }
            return m;
        }
    }

    /// <summary>Free mode: the object the user will move.</summary>
    public sealed class PickMessage : Message
    {
        public string Object;
        public override string Type { get { return "pick"; } }
        public override bool FromClient { get { return true; } }

        public override JObject ToJObject()
        {
            JObject o = base.ToJObject();
            o["object"] = Object;
            return o;
        }

        internal static PickMessage Parse(JObject o) { return new PickMessage { Object = Json.String(o, "object") }; }
    }

    /// <summary>Free mode: where the held object goes.</summary>
    public sealed class PlaceMessage : Message
    {
        public Vec3 Target;
        public override string Type { get { return "place"; } }
        public override bool FromClient { get { return true; } }

        public override JObject ToJObject()
        {
            JObject o = base.ToJObject();
            o["target"] = Target.ToJArray();
            return o;
        }

        internal static PlaceMessage Parse(JObject o) { return new PlaceMessage { Target = Json.Point(o, "target") }; }
    }

    /// <summary>The hand holds the prop (the server also sees it from the pose).</summary>
    public sealed class GrabbedMessage : Message
    {
        public override string Type { get { return "grabbed"; } }
        public override bool FromClient { get { return true; } }
    }

    /// <summary>The prop is down; <see cref="Position"/> is where it really stands, when known.</summary>
    public sealed class PlacedMessage : Message
    {
        public Vec3? Position;
        public override string Type { get { return "placed"; } }
        public override bool FromClient { get { return true; } }

        public override JObject ToJObject()
        {
            JObject o = base.ToJObject();
            if (Position.HasValue)
                o["position"] = Position.Value.ToJArray();
            return o;
        }

        internal static PlacedMessage Parse(JObject o)
        {
            JToken p = Json.Field(o, "position", false);
            return new PlacedMessage { Position = p == null ? (Vec3?)null : Vec3.FromToken(p, "position") };
        }
    }

    /// <summary>The hand touched the reset point (also seen from the pose within 5 cm).</summary>
    public sealed class ResetDoneMessage : Message
    {
        public override string Type { get { return "reset_done"; } }
        public override bool FromClient { get { return true; } }
    }

    public sealed class ByeMessage : Message
    {
        public override string Type { get { return "bye"; } }
        public override bool FromClient { get { return true; } }
    }

    // --- server → client ------------------------------------------------------------------------

    /// <summary>
    /// The largest unnoticeable redirection (docs/design.md §2). A redirection whose real hand moves by p
    /// while the virtual hand moves by v (x, y: the table plane) needs a reset when its angle θ is
    /// over <see cref="AngularDeg"/> or its translation gain g is over <see cref="Translation"/>.
    /// </summary>
    public sealed class Thresholds
    {
        /// <summary>g = |v|/|p|: only a virtual path longer than the real one is limited (the default).</summary>
        public const string OneSided = "one-sided";
        /// <summary>g = max(|v|/|p|, |p|/|v|): shrinking is limited as much as stretching.</summary>
        public const string TwoSided = "two-sided";
        /// <summary>Moves shorter than this (m) count as no move (docs/design.md §2: 1 mm).</summary>
        public const double MinMove = 1e-3;

        public double AngularDeg;
        public double Translation;
        public string Name;
        /// <summary>How g is read: <see cref="OneSided"/> (when the welcome says none) or <see cref="TwoSided"/>.</summary>
        public string TranslationRule = OneSided;

        /// <summary>
        /// The angle θ (degrees, [0, 180]) and the translation gain g under <see cref="TranslationRule"/>
        /// of the real move <paramref name="p"/> and the virtual move <paramref name="v"/> (x, y). Both
        /// shorter than <see cref="MinMove"/>: θ = 0, g = 1; only one: θ = 0, g = ∞.
        /// </summary>
        public void Gains(Vec3 p, Vec3 v, out double theta, out double g)
        {
            if (TranslationRule != OneSided && TranslationRule != TwoSided)
                throw new InvalidOperationException("unknown translation rule \"" + TranslationRule +
                                                    "\"; expected \"one-sided\" or \"two-sided\"");
            double lp = Math.Sqrt(p.X * p.X + p.Y * p.Y), lv = Math.Sqrt(v.X * v.X + v.Y * v.Y);
            bool smallP = lp < MinMove, smallV = lv < MinMove;
            if (smallP || smallV)
            {
                theta = 0.0;
                g = smallP && smallV ? 1.0 : double.PositiveInfinity;
                return;
            }
            double cos = (p.X * v.X + p.Y * v.Y) / (lp * lv);
            theta = Math.Acos(cos < -1.0 ? -1.0 : (cos > 1.0 ? 1.0 : cos)) * 180.0 / Math.PI;
            g = lv / lp;
            if (TranslationRule == TwoSided)
                g = Math.Max(g, lp / lv);
        }

        /// <summary>True when the redirection (real move <paramref name="p"/>, virtual move
        /// <paramref name="v"/>) needs a reset: θ &gt; <see cref="AngularDeg"/> or g &gt; <see cref="Translation"/>.</summary>
        public bool NeedsReset(Vec3 p, Vec3 v)
        {
            double theta, g;
            Gains(p, v, out theta, out g);
            return theta > AngularDeg || g > Translation;
        }
    }

    /// <summary>A user of the scene, as <c>welcome.scene.users</c> lists it.</summary>
    public sealed class SceneUser
    {
        public string Id;
        public Vec3 ResetPoint;
        public Vec3? RestPoint;
        /// <summary>The hand at the start (the reset point when the scene gives none).</summary>
        public Vec3 StartHand;
    }

    public sealed class WelcomeMessage : Message
    {
        public string Protocol;
        public string User;
        /// <summary>The scene as in its TOML file (table, users, props, objects; positions [x, y]).</summary>
        public JObject Scene;
        public Thresholds Thresholds;

        public override string Type { get { return "welcome"; } }
        public override bool FromClient { get { return false; } }

        /// <summary>The scene's entry for <paramref name="id"/> (null when absent).</summary>
        public SceneUser FindUser(string id)
        {
            JArray users = Scene == null ? null : Scene["users"] as JArray;
            if (users == null)
                return null;
            foreach (JToken t in users)
            {
                JObject u = t as JObject;
                if (u == null || Json.String(u, "id", false) != id)
                    continue;
                Vec3 reset = Json.Point(u, "reset_point");
                JToken rest = Json.Field(u, "rest_point", false);
                JToken hand = Json.Field(u, "hand", false);
                return new SceneUser
                {
                    Id = id, ResetPoint = reset,
                    RestPoint = rest == null ? (Vec3?)null : Vec3.FromToken(rest, "rest_point"),
                    StartHand = hand == null ? reset : Vec3.FromToken(hand, "hand")
                };
            }
            return null;
        }

        public override JObject ToJObject()
        {
            JObject o = base.ToJObject();
            o["protocol"] = Protocol;
            o["user"] = User;
            o["scene"] = Scene ?? new JObject();
            o["thresholds"] = new JObject { { "angular_deg", Thresholds.AngularDeg },
                                            { "translation", Thresholds.Translation }, { "name", Thresholds.Name },
                                            { "translation_rule", Thresholds.TranslationRule } };
            return o;
        }

        internal static WelcomeMessage Parse(JObject o)
        {
            JObject th = Json.Object(o, "thresholds");
            string rule = Json.String(th, "translation_rule", false) ?? Thresholds.OneSided;
            if (rule != Thresholds.OneSided && rule != Thresholds.TwoSided)
                throw new ProtocolException("thresholds.translation_rule: expected \"one-sided\" or \"two-sided\"");
            return new WelcomeMessage
            {
                Protocol = Json.String(o, "protocol"), User = Json.String(o, "user"), Scene = Json.Object(o, "scene"),
                Thresholds = new Thresholds
                {
                    AngularDeg = Json.Number(Json.Field(th, "angular_deg", true), "thresholds.angular_deg"),
                    Translation = Json.Number(Json.Field(th, "translation", true), "thresholds.translation"),
                    Name = Json.String(th, "name"), TranslationRule = rule
                }
            };
        }
    }

    /// <summary>Script mode: what to move where.</summary>
    public sealed class TaskMessage : Message
    {
        public string Object;
        public Vec3 Target;
        public long? Move;

        public override string Type { get { return "task"; } }
        public override bool FromClient { get { return false; } }

        public override JObject ToJObject()
        {
            JObject o = base.ToJObject();
            o["object"] = Object;
            o["target"] = Target.ToJArray();
            o["move"] = Move.HasValue ? new JValue(Move.Value) : JValue.CreateNull();
            return o;
        }

        internal static TaskMessage Parse(JObject o)
        {
            JToken move = Json.Field(o, "move", false);
            return new TaskMessage { Object = Json.String(o, "object"), Target = Json.Point(o, "target"),
                                     Move = move == null ? (long?)null : Json.Integer(move, "move") };
        }
    }

    /// <summary>
    /// A redirection to perform: a client that warps locally needs only this (see <see cref="BodyWarp"/>).
    /// The real hand goes to <see cref="PhysicalTarget"/> while the virtual hand goes to
    /// <see cref="VirtualTarget"/>; when <see cref="Reset"/> is true it touches <see cref="ResetPoint"/> first.
    /// The server's warp starts at (<see cref="WarpOriginReal"/>, <see cref="WarpOriginVirtual"/>).
    /// </summary>
    public sealed class PlanMessage : Message
    {
        /// <summary>"pick" or "place".</summary>
        public string Phase;
        public string Object;
        public string Prop;
        public Vec3 PhysicalTarget;
        public Vec3 VirtualTarget;
        public Vec3 OriginReal;
        public Vec3 OriginVirtual;
        public bool Reset;
        public Vec3 ResetPoint;
        /// <summary>Where the server's warp for this plan starts: the real hand when it was planned
        /// (on a plan sent again on reconnection, the start of the warp under way now, e.g. the reset
        /// point once the reset is done). Null from servers that do not send it. For a place plan it
        /// is not <see cref="OriginReal"/>, the prop: the hand grabbed within 2 cm of it.</summary>
        public Vec3? WarpOriginReal;
        /// <summary>The virtual hand at <see cref="WarpOriginReal"/> (null with it).</summary>
        public Vec3? WarpOriginVirtual;

        public override string Type { get { return "plan"; } }
        public override bool FromClient { get { return false; } }

        public bool IsPick { get { return Phase == "pick"; } }

        /// <summary>The same redirection, whatever its <see cref="Reset"/> flag and warp origin (a
        /// plan sent again on reconnection has reset false, and the reset point as its warp origin,
        /// once the server saw the reset done).</summary>
        public bool SameRedirection(PlanMessage other)
        {
            return other != null && Phase == other.Phase && Object == other.Object && Prop == other.Prop &&
                   PhysicalTarget == other.PhysicalTarget && VirtualTarget == other.VirtualTarget &&
                   OriginReal == other.OriginReal && OriginVirtual == other.OriginVirtual &&
                   ResetPoint == other.ResetPoint;
        }

        public override JObject ToJObject()
        {
            JObject o = base.ToJObject();
            o["phase"] = Phase;
            o["object"] = Object;
            o["prop"] = Prop;
            o["physical_target"] = PhysicalTarget.ToJArray();
            o["virtual_target"] = VirtualTarget.ToJArray();
            o["origin_real"] = OriginReal.ToJArray();
            o["origin_virtual"] = OriginVirtual.ToJArray();
            o["reset"] = Reset;
            o["reset_point"] = ResetPoint.ToJArray();
            if (WarpOriginReal.HasValue)
                o["warp_origin_real"] = WarpOriginReal.Value.ToJArray();
            if (WarpOriginVirtual.HasValue)
                o["warp_origin_virtual"] = WarpOriginVirtual.Value.ToJArray();
            return o;
        }

        internal static PlanMessage Parse(JObject o)
        {
            string phase = Json.String(o, "phase");
            if (phase != "pick" && phase != "place")
                throw new ProtocolException("phase: expected \"pick\" or \"place\"");
            return new PlanMessage
            {
                Phase = phase, Object = Json.String(o, "object"), Prop = Json.String(o, "prop"),
                PhysicalTarget = Json.Point(o, "physical_target"), VirtualTarget = Json.Point(o, "virtual_target"),
                OriginReal = Json.Point(o, "origin_real"), OriginVirtual = Json.Point(o, "origin_virtual"),
                Reset = Json.Bool(o, "reset"), ResetPoint = Json.Point(o, "reset_point"),
                WarpOriginReal = Json.OptionalPoint(o, "warp_origin_real"),
                WarpOriginVirtual = Json.OptionalPoint(o, "warp_origin_virtual")
            };
        }
    }

    /// <summary>The answer to one pose: virtual hand = real hand + offset (offset z = 0).</summary>
    public sealed class OffsetMessage : Message
    {
        public long Seq;
        public Vec3 Offset;
        public Vec3 VirtualHand;

        public override string Type { get { return "offset"; } }
        public override bool FromClient { get { return false; } }

        public override JObject ToJObject()
        {
            JObject o = base.ToJObject();
            o["seq"] = Seq;
            o["offset"] = Offset.ToJArray();
            o["virtual_hand"] = VirtualHand.ToJArray();
            return o;
        }

        internal static OffsetMessage Parse(JObject o)
        {
            return new OffsetMessage { Seq = Json.Integer(Json.Field(o, "seq", true), "seq"),
                                       Offset = Json.Point(o, "offset"), VirtualHand = Json.Point(o, "virtual_hand") };
        }
    }

    /// <summary>Show the reset point: the user must touch it before the redirection goes on.</summary>
    public sealed class ResetPromptMessage : Message
    {
        public Vec3 ResetPoint;
        public override string Type { get { return "reset_prompt"; } }
        public override bool FromClient { get { return false; } }

        public override JObject ToJObject()
        {
            JObject o = base.ToJObject();
            o["reset_point"] = ResetPoint.ToJArray();
            return o;
        }

        internal static ResetPromptMessage Parse(JObject o)
        {
            return new ResetPromptMessage { ResetPoint = Json.Point(o, "reset_point") };
        }
    }

    /// <summary>The reset is done: hide the reset point.</summary>
    public sealed class ResetClearMessage : Message
    {
        public override string Type { get { return "reset_clear"; } }
        public override bool FromClient { get { return false; } }
    }

    /// <summary>One user as <c>state.users</c> shows it.</summary>
    public sealed class UserStatus
    {
        /// <summary>idle, reset_pick, reaching, holding, reset_place, carrying or returning.</summary>
        public string Phase;
        public bool Connected;
        public Vec3? HandReal;
        public Vec3? HandVirtual;
        /// <summary>Everything the server sent for this user (later versions may add fields).</summary>
        public JObject Raw;
    }

    /// <summary>The scene as it stands: to every user on every change.</summary>
    public sealed class StateMessage : Message
    {
        public Dictionary<string, Vec3> Props = new Dictionary<string, Vec3>();
        public Dictionary<string, Vec3> Objects = new Dictionary<string, Vec3>();
        public Dictionary<string, UserStatus> Users = new Dictionary<string, UserStatus>();

        public override string Type { get { return "state"; } }
        public override bool FromClient { get { return false; } }

        public override JObject ToJObject()
        {
            JObject o = base.ToJObject();
            var props = new JObject();
            foreach (var kv in Props) props[kv.Key] = kv.Value.ToJArray();
            var objects = new JObject();
            foreach (var kv in Objects) objects[kv.Key] = kv.Value.ToJArray();
            var users = new JObject();
            foreach (var kv in Users)
            {
                JObject u = kv.Value.Raw != null ? (JObject)kv.Value.Raw.DeepClone() : new JObject();
                u["phase"] = kv.Value.Phase;
                u["connected"] = kv.Value.Connected;
                if (kv.Value.HandReal.HasValue) u["hand_real"] = kv.Value.HandReal.Value.ToJArray();
                if (kv.Value.HandVirtual.HasValue) u["hand_virtual"] = kv.Value.HandVirtual.Value.ToJArray();
                users[kv.Key] = u;
            }
            o["props"] = props;
            o["objects"] = objects;
            o["users"] = users;
            return o;
        }

        internal static StateMessage Parse(JObject o)
        {
            var m = new StateMessage();
            foreach (var kv in Json.Object(o, "props"))
                m.Props[kv.Key] = Vec3.FromToken(kv.Value, "props." + kv.Key);
            foreach (var kv in Json.Object(o, "objects"))
                m.Objects[kv.Key] = Vec3.FromToken(kv.Value, "objects." + kv.Key);
            foreach (var kv in Json.Object(o, "users"))
            {
                JObject u = kv.Value as JObject;
                if (u == null)
                    throw new ProtocolException("users." + kv.Key + ": expected an object");
                JToken real = Json.Field(u, "hand_real", false), virt = Json.Field(u, "hand_virtual", false);
                JToken connected = Json.Field(u, "connected", false);
                m.Users[kv.Key] = new UserStatus
                {
                    Phase = Json.String(u, "phase", false),
                    Connected = connected != null && connected.Type == JTokenType.Boolean && (bool)connected,
                    HandReal = real == null ? (Vec3?)null : Vec3.FromToken(real, "hand_real"),
                    HandVirtual = virt == null ? (Vec3?)null : Vec3.FromToken(virt, "hand_virtual"),
                    Raw = u
                };
            }
            return m;
        }
    }

    /// <summary>One user's figures at the end of a session (<c>session_done.users</c>).</summary>
    public sealed class UserFigures
    {
        public long Moves;
        public long Redirections;
        public long Resets;
        /// <summary>Resets over redirections (0 with no redirection).</summary>
        public double ResetRate;
        /// <summary>The real hand's path over the user's moves (m).</summary>
        public double HandDistanceM;

        public JObject ToJObject()
        {
            return new JObject { { "moves", Moves }, { "redirections", Redirections }, { "resets", Resets },
                                 { "reset_rate", ResetRate }, { "hand_distance_m", HandDistanceM } };
        }

        internal static UserFigures Parse(JObject o, string where)
        {
            return new UserFigures
            {
                Moves = Json.Integer(Json.Field(o, "moves", true), where + ".moves"),
                Redirections = Json.Integer(Json.Field(o, "redirections", true), where + ".redirections"),
                Resets = Json.Integer(Json.Field(o, "resets", true), where + ".resets"),
                ResetRate = Json.Number(Json.Field(o, "reset_rate", true), where + ".reset_rate"),
                HandDistanceM = Json.Number(Json.Field(o, "hand_distance_m", true), where + ".hand_distance_m")
            };
        }
    }

    /// <summary>
    /// The session is over (every scripted move done): to every user once, and again to a user who
    /// connects after, the session then being read-only. A scene shows "session over" (and the
    /// figures); the client may stop streaming.
    /// </summary>
    public sealed class SessionDoneMessage : Message
    {
        /// <summary>The participant the session was run for (<c>pihr serve --participant</c>); null if none.</summary>
        public string Participant;
        /// <summary>When it ended, ISO 8601 in UTC, as the server wrote it (see <see cref="EndedAtUtc"/>).</summary>
        public string EndedAt;
        /// <summary>From the first user's first move to the last user's last one (s).</summary>
        public double CompletionTimeS;
        /// <summary>Resets over redirections, over every user.</summary>
        public double ResetRate;
        public Dictionary<string, UserFigures> Users = new Dictionary<string, UserFigures>();

        public override string Type { get { return "session_done"; } }
        public override bool FromClient { get { return false; } }

        /// <summary><see cref="EndedAt"/> as a time (null when it does not read as ISO 8601).</summary>
        public DateTimeOffset? EndedAtUtc
        {
            get
            {
                DateTimeOffset t;
                return DateTimeOffset.TryParse(EndedAt, System.Globalization.CultureInfo.InvariantCulture,
                                               System.Globalization.DateTimeStyles.AssumeUniversal, out t)
                    ? t.ToUniversalTime() : (DateTimeOffset?)null;
            }
        }

        public override JObject ToJObject()
        {
            JObject o = base.ToJObject();
            if (Participant != null)
                o["participant"] = Participant;
            o["ended_at"] = EndedAt;
            o["completion_time_s"] = CompletionTimeS;
            o["reset_rate"] = ResetRate;
            var users = new JObject();
            foreach (var kv in Users)
                users[kv.Key] = kv.Value.ToJObject();
            o["users"] = users;
            return o;
        }

        internal static SessionDoneMessage Parse(JObject o)
        {
            var m = new SessionDoneMessage
            {
                Participant = Json.String(o, "participant", false), EndedAt = Json.String(o, "ended_at"),
                CompletionTimeS = Json.Number(Json.Field(o, "completion_time_s", true), "completion_time_s"),
                ResetRate = Json.Number(Json.Field(o, "reset_rate", true), "reset_rate")
            };
            foreach (var kv in Json.Object(o, "users"))
            {
                JObject u = kv.Value as JObject;
                if (u == null)
                    throw new ProtocolException("users." + kv.Key + ": expected an object");
                m.Users[kv.Key] = UserFigures.Parse(u, "users." + kv.Key);
            }
            return m;
        }
    }

    public sealed class ErrorMessage : Message
    {
        /// <summary>bad_message, hello_first, auth, protocol, unknown_session, already_joined,
        /// replaced, rate_limited, too_large; or from the session: busy, not_owner, …</summary>
        public string Code;
        public string Message;

        public override string Type { get { return "error"; } }
        public override bool FromClient { get { return false; } }

        public override JObject ToJObject()
        {
            JObject o = base.ToJObject();
            o["code"] = Code;
            o["message"] = Message;
            return o;
        }

        internal static ErrorMessage Parse(JObject o)
        {
            return new ErrorMessage { Code = Json.String(o, "code"), Message = Json.String(o, "message") };
        }
    }

    /// <summary>A server frame of a type this version does not know (a later version's): ignore it.</summary>
    public sealed class UnknownMessage : Message
    {
        public string TypeName;
        public JObject Raw;
        public override string Type { get { return TypeName; } }
        public override bool FromClient { get { return false; } }
        public override JObject ToJObject() { return Raw; }
    }

    /// <summary>Protocol 1.0: parse any frame, by its <c>type</c>.</summary>
    public static class Protocol
    {
        public const string Version = "1.0";

        /// <summary>The message types of each direction, as protocol/schema/index.json lists them.</summary>
        public static readonly string[] ClientToServer =
            { "hello", "pose", "pick", "place", "grabbed", "placed", "reset_done", "bye" };
        public static readonly string[] ServerToClient =
            { "welcome", "task", "plan", "offset", "reset_prompt", "reset_clear", "state", "session_done", "error" };

        /// <summary>One frame (either direction) as its message; an unknown type gives an
        /// <see cref="UnknownMessage"/>; a malformed frame throws <see cref="ProtocolException"/>.</summary>
        public static Message Parse(string text)
        {
            JObject o = Json.ParseObject(text);
            string type = Json.String(o, "type");
            switch (type)
            {
                case "hello": return HelloMessage.Parse(o);
                case "pose": return PoseMessage.Parse(o);
                case "pick": return PickMessage.Parse(o);
                case "place": return PlaceMessage.Parse(o);
                case "grabbed": return new GrabbedMessage();
                case "placed": return PlacedMessage.Parse(o);
                case "reset_done": return new ResetDoneMessage();
                case "bye": return new ByeMessage();
                case "welcome": return WelcomeMessage.Parse(o);
                case "task": return TaskMessage.Parse(o);
                case "plan": return PlanMessage.Parse(o);
                case "offset": return OffsetMessage.Parse(o);
                case "reset_prompt": return ResetPromptMessage.Parse(o);
                case "reset_clear": return new ResetClearMessage();
                case "state": return StateMessage.Parse(o);
                case "session_done": return SessionDoneMessage.Parse(o);
                case "error": return ErrorMessage.Parse(o);
                default: return new UnknownMessage { TypeName = type, Raw = o };
            }
        }

        /// <summary>Checks a client message before it goes out: the server refuses non-finite
        /// numbers, numbers over 10 km from the origin and negative seq (error bad_message).</summary>
        public static void Validate(Message m)
        {
            var pose = m as PoseMessage;
            if (pose != null)
            {
                if (pose.Seq < 0) throw new ArgumentException("pose.seq must be non-negative");
                if (double.IsNaN(pose.T) || double.IsInfinity(pose.T) || pose.T < 0)
                    throw new ArgumentException("pose.t must be finite and non-negative");
                CheckPoint(pose.Hand, "pose.hand");
                if (pose.Props != null)
                    foreach (var kv in pose.Props) CheckPoint(kv.Value, "pose.props." + kv.Key);
            }
            var place = m as PlaceMessage;
            if (place != null) CheckPoint(place.Target, "place.target");
            var placed = m as PlacedMessage;
            if (placed != null && placed.Position.HasValue) CheckPoint(placed.Position.Value, "placed.position");
        }

        private static void CheckPoint(Vec3 p, string field)
        {
            if (!p.IsFinite || Math.Abs(p.X) > 1e4 || Math.Abs(p.Y) > 1e4 || Math.Abs(p.Z) > 1e4)
                throw new ArgumentException(field + " must be finite and within 10 km of the table origin");
        }
    }
}
